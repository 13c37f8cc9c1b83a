"""Filters that keep one independent belief per robot: DR, SL and the NAIVE pairwise fusion.

- DR: odometry only (paper §III).
- SL: each robot alone with the known static landmarks (Leonard & Durrant-Whyte); a robot that
  sees no landmark (e.g. the paper's robot 2, or MRCLAM "blind" robots 3–5) is dead reckoning.
- NAIVE: SL plus the pairwise joint update of §1.3 with P_ij ≡ 0 every time and no factors. It
  double-counts shared information and is the overconfidence baseline (estimation.md §4).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from dcl_hil.estimator.ekf import ekf_update, pose_ok
from dcl_hil.estimator.events import (
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.models import (
    innovation,
    landmark_model,
    predict,
    relative_model,
    wrap,
    wrap_array,
)
from dcl_hil.estimator.team import InputClock, TeamMethod


class Independent(TeamMethod):
    """Per-robot (x, P, clock); subclasses choose which measurements they use."""

    def __init__(
        self,
        initial: Mapping[int, tuple[np.ndarray, np.ndarray]],
        t0: float,
        config: FilterConfig | None = None,
        *,
        use_landmarks: bool | None = None,
    ) -> None:
        super().__init__(initial, t0, config, use_landmarks=use_landmarks)
        self.x = {r: x.copy() for r, (x, _) in self.initial.items()}
        self.P = {r: P.copy() for r, (_, P) in self.initial.items()}
        self.clocks = {r: InputClock(self.t0) for r in self.robots}

    def _belief(self, robot: int):
        return self.x[robot], self.P[robot], self.clocks[robot]

    def _clock(self, robot: int) -> InputClock:
        return self.clocks[robot]

    def _propagator(self, robot: int):
        def propagate(dt: float, v: float, w: float) -> bool:
            cfg = self.config
            x, P, _ = predict(
                self.x[robot], self.P[robot], v, w, dt, cfg.midpoint, cfg.noise, jacobian=False
            )
            if not pose_ok(x, P):
                return False
            self.x[robot], self.P[robot] = x, P
            return True

        return propagate

    def _predict(self, robot: int, t: float) -> bool:
        return self._predict_with(self.clocks[robot], t, self._propagator(robot))

    def _odometry(self, ev: OdometryInput) -> bool:
        return self._advance(self.clocks[ev.robot], ev, self._propagator(ev.robot))

    def _landmark(self, ev: LandmarkObservation, landmark: np.ndarray) -> None:
        acc = self.accounting
        if not self._predict(ev.robot, ev.t):
            acc.reject("landmark", "covariance")
            return
        model = landmark_model(self.x[ev.robot], landmark)
        if model is None:
            acc.reject("landmark", "geometry")
            return
        z_hat, H = model
        r = innovation(np.array([ev.range, ev.bearing]), z_hat)
        x, P, d2 = ekf_update(self.x[ev.robot], self.P[ev.robot], H, r, ev.R, self.config.gate)
        acc.nis["landmark"].append(d2)
        if x is None:
            acc.count("landmark", "gated")
            return
        x[2] = wrap(x[2])
        if not pose_ok(x, P):
            acc.reject("landmark", "covariance")
            return
        self.x[ev.robot], self.P[ev.robot] = x, P
        acc.count("landmark", "fused")


class DeadReckoning(Independent):
    name = "DR"


class SingleRobotLandmarks(Independent):
    name = "SL"
    uses_landmarks = True


class Naive(Independent):
    """SL + pairwise relative updates that assume P_ij = 0 (both robots updated)."""

    name = "NAIVE"
    uses_landmarks = True
    uses_robots = True

    def _relative(self, ev: RobotObservation) -> None:
        i, j = ev.observer, ev.observed
        acc = self.accounting
        if not (self._predict(i, ev.t) and self._predict(j, ev.t)):
            acc.reject("robot", "covariance")
            return
        model = relative_model(self.x[i], self.x[j])
        if model is None:
            acc.reject("robot", "geometry")
            return
        z_hat, H1, H2 = model
        r = innovation(np.array([ev.range, ev.bearing]), z_hat)
        P = np.zeros((6, 6))
        P[:3, :3], P[3:, 3:] = self.P[i], self.P[j]
        x = np.concatenate([self.x[i], self.x[j]])
        x, P, d2 = ekf_update(x, P, np.hstack([H1, H2]), r, ev.R, self.config.gate)
        acc.nis["robot"].append(d2)
        if x is None:
            acc.count("robot", "gated")
            return
        x[2::3] = wrap_array(x[2::3])
        if not (pose_ok(x[:3], P[:3, :3]) and pose_ok(x[3:], P[3:, 3:])):
            acc.reject("robot", "covariance")
            return
        self.x[i], self.P[i] = x[:3], P[:3, :3]
        self.x[j], self.P[j] = x[3:], P[3:, 3:]
        acc.count("robot", "fused")
