"""One joint EKF over all robots: CCL, CCL-LM (paper §III) and the Schmidt-CCL test oracle.

State X = [X_1; …; X_N], covariance P (3N×3N). Prediction of robot i touches only its rows and
columns (P_i· ← F_i P_i·, P_·i ← P_·i F_iᵀ, P_ii += G Q Gᵀ), so robots may sit at different filter
times: P_ik is always cov(X_i(t_i), X_k(t_k)). This is the paper's eq. 3 with the typo corrected,
P12⁺ = F1 P12 F2ᵀ, applied one side at a time.

Updates are block-sparse: H has non-zero 2×3 blocks only for the participants, so PHᵀ, S and
the Joseph form cost O(N²) instead of O(N³). The Schmidt oracle (estimation.md §3.1) zeroes the
gain rows of every robot outside the participant set; Joseph form is then required (its gain is
not optimal), and we use Joseph form for the optimal CCL gain too.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from dcl_hil.estimator.ekf import inv_sym2, nis2, passes_gate, pose_ok, symmetrize
from dcl_hil.estimator.events import (
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.messages import DetectionUpload, OdometryUpload
from dcl_hil.estimator.models import (
    innovation,
    landmark_model,
    predict,
    relative_model,
    wrap,
)
from dcl_hil.estimator.team import InputClock, TeamMethod


def sum_blocks(M: np.ndarray, slices) -> np.ndarray:
    """M Hᵀ for a block-sparse H: Σ over the participants' (columns, 2×3 block) of M[:, s] Hₛᵀ."""
    (s0, H0), *rest = slices
    out = M[:, s0] @ H0.T
    for s, H in rest:
        out += M[:, s] @ H.T
    return out


class JointEKF(TeamMethod):
    """Centralized EKF over the whole team; `schmidt=True` gives the Schmidt-CCL oracle."""

    name = "CCL"
    uses_robots = True
    schmidt = False

    def __init__(
        self,
        initial: Mapping[int, tuple[np.ndarray, np.ndarray]],
        t0: float,
        config: FilterConfig | None = None,
        *,
        use_landmarks: bool | None = None,
        cross0: Mapping[tuple[int, int], np.ndarray] | None = None,
    ) -> None:
        super().__init__(initial, t0, config, use_landmarks=use_landmarks)
        n = len(self.robots)
        self.index = {r: k for k, r in enumerate(self.robots)}
        self._slices = {r: slice(3 * k, 3 * k + 3) for r, k in self.index.items()}
        self.X = np.concatenate([self.initial[r][0] for r in self.robots])
        self.P = np.zeros((3 * n, 3 * n))
        for r, k in self.index.items():
            self.P[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = self.initial[r][1]
        for (a, b), Pab in (cross0 or {}).items():  # initial correlation, e.g. a non-symmetric P12
            self.P[self._s(a), self._s(b)] = Pab
            self.P[self._s(b), self._s(a)] = np.asarray(Pab).T
        self.clocks = {r: InputClock(self.t0) for r in self.robots}
        self.upload_bytes = 0
        self.upload_messages = 0

    def _s(self, robot: int) -> slice:
        return self._slices[robot]

    def _clock(self, robot: int) -> InputClock:
        return self.clocks[robot]

    def _belief(self, robot: int):
        s = self._s(robot)
        return self.X[s], self.P[s, s], self.clocks[robot]

    def covariance(self, a: int, b: int) -> np.ndarray:
        """The joint block P_ab (a copy)."""
        return self.P[self._s(a), self._s(b)].copy()

    # -- streaming cost: what each robot would upload to the centre (estimation.md §7.5) --------
    def _upload(self, message_type: type[OdometryUpload | DetectionUpload]) -> None:
        """Count one upload; the messages are fixed-size, so its bytes are `size()`."""
        self.upload_bytes += message_type.size()
        self.upload_messages += 1

    def comm_stats(self) -> dict[str, float]:
        return {"upload_messages": self.upload_messages, "upload_bytes": self.upload_bytes}

    # -- prediction ------------------------------------------------------------------------------
    def _propagator(self, robot: int):
        s = self._s(robot)

        def propagate(dt: float, v: float, w: float) -> bool:
            cfg, P = self.config, self.P
            x_i, P_ii, F = predict(self.X[s], P[s, s], v, w, dt, cfg.midpoint, cfg.noise)
            rows = F @ P[s, :]  # P_i· ← F P_i·; P is symmetric, so P_·i ← (F P_i·)ᵀ
            if not pose_ok(x_i, P_ii):  # the rows are then finite too (|P_ik| ≤ √(P_ii P_kk))
                return False
            self.X[s] = x_i
            P[s, :] = rows
            P[:, s] = rows.T
            P[s, s] = P_ii  # F P_ii Fᵀ + G Q Gᵀ
            return True

        return propagate

    def _predict(self, robot: int, t: float) -> bool:
        return self._predict_with(self.clocks[robot], t, self._propagator(robot))

    def _odometry(self, ev: OdometryInput) -> bool:
        self._upload(OdometryUpload)
        return self._advance(self.clocks[ev.robot], ev, self._propagator(ev.robot))

    # -- updates ---------------------------------------------------------------------------------
    def _update(self, blocks, r: np.ndarray, R: np.ndarray, kind: str) -> None:
        """Block-sparse Joseph update; blocks = [(robot, H_block 2×3), …]."""
        P = self.P
        slices = [(self._s(rb), H) for rb, H in blocks]
        PHt = sum_blocks(P, slices)
        S = R.copy()
        for s, H in slices:
            S += H @ PHt[s]
        S_inv = inv_sym2(S)
        d2 = nis2(r, S_inv)
        self.accounting.nis[kind].append(d2)
        if not passes_gate(d2, self.config.gate):
            self.accounting.count(kind, "gated")
            return
        K = PHt @ S_inv
        if self.schmidt:
            mask = np.zeros(len(self.X), dtype=bool)
            for s, _ in slices:
                mask[s] = True
            K[~mask] = 0.0
        X = self.X + K @ r
        for k in range(2, len(X), 3):  # scalar `wrap` as in DCL; cheaper than numpy for few robots
            X[k] = wrap(X[k])
        A = P - K @ PHt.T
        P = symmetrize(A - sum_blocks(A, slices) @ K.T + K @ R @ K.T)
        # all finite, and every participant's block PD: the measurement's information enters
        # there; the other robots' blocks shrink only through their correlation with them
        healthy = np.isfinite(X).all() and np.isfinite(P).all()
        if not (healthy and all(pose_ok(X[s], P[s, s]) for s, _ in slices)):
            self.accounting.reject(kind, "covariance")
            return
        self.X, self.P = X, P
        self.accounting.count(kind, "fused")

    def _landmark(self, ev: LandmarkObservation, landmark: np.ndarray) -> None:
        self._upload(DetectionUpload)
        if not self._predict(ev.robot, ev.t):
            self.accounting.reject("landmark", "covariance")
            return
        model = landmark_model(self.X[self._s(ev.robot)], landmark)
        if model is None:
            self.accounting.reject("landmark", "geometry")
            return
        z_hat, H1 = model
        r = innovation(np.array([ev.range, ev.bearing]), z_hat)
        self._update([(ev.robot, H1)], r, np.asarray(ev.R, dtype=float), "landmark")

    def _relative(self, ev: RobotObservation) -> None:
        self._upload(DetectionUpload)
        if not (self._predict(ev.observer, ev.t) and self._predict(ev.observed, ev.t)):
            self.accounting.reject("robot", "covariance")
            return
        model = relative_model(self.X[self._s(ev.observer)], self.X[self._s(ev.observed)])
        if model is None:
            self.accounting.reject("robot", "geometry")
            return
        z_hat, H1, H2 = model
        r = innovation(np.array([ev.range, ev.bearing]), z_hat)
        blocks = [(ev.observer, H1), (ev.observed, H2)]
        self._update(blocks, r, np.asarray(ev.R, dtype=float), "robot")


class CCL(JointEKF):
    """Centralized CL, relative measurements only."""

    name = "CCL"


class CCLLM(JointEKF):
    """Centralized CL with static landmarks (dual landmarks)."""

    name = "CCL-LM"
    uses_landmarks = True


class SchmidtCCL(JointEKF):
    """Test oracle: centralized, but only participants' gain rows are non-zero (§3.1)."""

    name = "SCHMIDT-CCL"
    schmidt = True
