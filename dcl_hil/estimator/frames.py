"""Bootstrap of an unknown initial transform between two robots' odometry frames.

Robot 2 starts with a heading ψ relative to robot 1 anywhere in [−π, π) and an unknown position.
The unknown is the rigid transform T = (t_x, t_y, ψ) taking robot 2's odometry frame O2 into
robot 1's frame O1. Each mutual observation k (robot 1 sees robot 2 at range ρ_k, bearing φ_k at
t_k) gives, with both robots' odometry poses a_k (in O1) and b_k (in O2) at t_k,

    a_k.p + R(a_k.θ)·ρ_k[cos φ_k, sin φ_k]  =  R(ψ)·(b_k.p + R(b_k.θ)·c2) + t       (c2: the
    cylinder's offset on robot 2),

a 2-D point registration with known correspondences. Method:
1. closed form: weighted Procrustes (Umeyama without scale) of the observed points m_k onto
   robot 2's own odometry points q_k; any ψ in [−π, π) is found, no initial guess needed;
2. refinement: Gauss–Newton on the range–bearing residuals, each weighted by
   S_k = R_k + H_a Σa_k H_aᵀ + H_b Σb_k H_bᵀ (measurement plus both odometry covariances, taken
   as independent across k: an approximation, since dead-reckoning errors are correlated);
   Cov(T) = (Σ J_kᵀ S_k⁻¹ J_k)⁻¹; residuals beyond the χ²₂ gate are dropped and the fit redone.

Observability. One fix gives robot 2's position but leaves ψ free: the heading comes from
robot 2's *own* displacement between fixes, seen in both frames. So it needs ≥ 2 fixes at
distinct robot-2 odometry positions (robot 2 must translate; robot 1's motion alone does not
help; robot 2 turning on the spot helps only through a non-zero c2), and ψ's std is about
σ_point/(spread·√n). `ready` requires n ≥ min_observations, robot-2 spread ≥ min_spread and
std(ψ), std(t) below their limits; `reason` says which condition is missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.frontend.points import wrap_angle
from dcl_hil.estimator.sync import OdometryBuffer

CHI2_2DOF_99 = 9.210340371976182


def rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True, slots=True)
class BootstrapConfig:
    """Readiness limits and the robot-2 cylinder offset c2 (in robot 2's base_link)."""

    min_observations: int = 3
    min_spread: float = 0.2
    max_heading_std: float = math.radians(3.0)
    max_position_std: float = 0.1
    gate: float = CHI2_2DOF_99
    offset2: tuple[float, float] = (0.0, 0.0)
    iterations: int = 10
    max_observations: int = 500

    def __post_init__(self) -> None:
        if self.min_observations < 2:
            raise ConfigError("frames.min_observations", f"{self.min_observations!r} must be >= 2")
        for name in ("min_spread", "max_heading_std", "max_position_std", "gate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"frames.{name}", f"{value!r} must be positive")


@dataclass(frozen=True, slots=True)
class MutualObservation:
    """z = (ρ, φ) of robot 2 in robot 1's base_link with covariance R, and both odometry poses
    (x, y, θ) at the same time t with their odometry-frame covariances (3×3, zero if unknown)."""

    t: float
    z: np.ndarray
    R: np.ndarray
    pose1: np.ndarray
    pose2: np.ndarray
    cov1: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    cov2: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))


@dataclass(frozen=True, slots=True)
class FrameEstimate:
    """T = (t_x, t_y, ψ) from O2 into O1 with its 3×3 covariance, and whether it can be used."""

    transform: np.ndarray
    cov: np.ndarray
    ready: bool
    n_used: int
    n_rejected: int
    spread: float
    reason: str

    def apply(self, pose2: np.ndarray, cov2: np.ndarray | None = None):
        """Robot 2's O2 pose expressed in O1, with covariance (transform's plus the pose's)."""
        tx, ty, psi = self.transform
        r = rot(psi)
        p = r @ np.asarray(pose2[:2]) + np.array([tx, ty])
        pose = np.array([p[0], p[1], float(wrap_angle(pose2[2] + psi))])
        j_t = np.zeros((3, 3))
        j_t[:2, :2] = np.eye(2)
        j_t[:2, 2] = np.array([[0.0, -1.0], [1.0, 0.0]]) @ r @ np.asarray(pose2[:2])
        j_t[2, 2] = 1.0
        j_b = np.eye(3)
        j_b[:2, :2] = r
        cov = j_t @ self.cov @ j_t.T
        if cov2 is not None:
            cov = cov + j_b @ cov2 @ j_b.T
        return pose, 0.5 * (cov + cov.T)


def _points(obs: list[MutualObservation], offset2: np.ndarray):
    """Observed robot-2 points m_k in O1 and its own odometry points q_k in O2."""
    m = np.array(
        [
            o.pose1[:2]
            + rot(o.pose1[2]) @ (o.z[0] * np.array([math.cos(o.z[1]), math.sin(o.z[1])]))
            for o in obs
        ]
    )
    q = np.array([o.pose2[:2] + rot(o.pose2[2]) @ offset2 for o in obs])
    return m, q


def _procrustes(m: np.ndarray, q: np.ndarray, w: np.ndarray) -> np.ndarray:
    w = w / w.sum()
    mc, qc = w @ m, w @ q
    dm, dq = m - mc, q - qc
    cross = np.sum(w * (dq[:, 0] * dm[:, 1] - dq[:, 1] * dm[:, 0]))
    dot = np.sum(w * (dq[:, 0] * dm[:, 0] + dq[:, 1] * dm[:, 1]))
    psi = math.atan2(cross, dot)
    t = mc - rot(psi) @ qc
    return np.array([t[0], t[1], psi])


def _linearize(o: MutualObservation, T: np.ndarray, offset2: np.ndarray):
    """Residual (2,), Jacobian wrt T (2, 3) and innovation covariance (2, 2) of one fix."""
    r_psi = rot(T[2])
    q = o.pose2[:2] + rot(o.pose2[2]) @ offset2
    p2 = r_psi @ q + T[:2]
    d = p2 - o.pose1[:2]
    qq = float(d @ d)
    rho = math.sqrt(qq)
    h = np.array([rho, math.atan2(d[1], d[0]) - o.pose1[2]])
    hp = np.array([[d[0] / rho, d[1] / rho], [-d[1] / qq, d[0] / qq]])  # ∂ẑ/∂p2
    perp = np.array([[0.0, -1.0], [1.0, 0.0]])
    jac = np.hstack([hp, (hp @ perp @ r_psi @ q)[:, None]])
    h1 = np.hstack([-hp, np.array([[0.0], [-1.0]])])  # ∂ẑ/∂(robot 1 pose)
    h2 = np.hstack([hp @ r_psi, (hp @ r_psi @ perp @ rot(o.pose2[2]) @ offset2)[:, None]])
    s = o.R + h1 @ o.cov1 @ h1.T + h2 @ o.cov2 @ h2.T
    res = o.z - h
    res[1] = float(wrap_angle(res[1]))
    return res, jac, s


def solve_transform(
    obs: list[MutualObservation], config: BootstrapConfig | None = None
) -> FrameEstimate:
    """Closed-form start, gated Gauss–Newton refinement, covariance and readiness (see module)."""
    cfg = config or BootstrapConfig()
    offset2 = np.asarray(cfg.offset2, dtype=float)
    nan3 = np.full(3, np.nan)
    if len(obs) < 2:
        return FrameEstimate(
            nan3,
            np.full((3, 3), np.inf),
            False,
            len(obs),
            0,
            0.0,
            f"{len(obs)} observation(s): need >= {cfg.min_observations}",
        )
    m, q = _points(obs, offset2)
    keep = np.ones(len(obs), dtype=bool)
    T = _procrustes(m, q, 1.0 / np.array([o.R[0, 0] + o.z[0] ** 2 * o.R[1, 1] for o in obs]))
    info = np.zeros((3, 3))
    for _ in range(3):
        for _it in range(cfg.iterations):
            info, grad = np.zeros((3, 3)), np.zeros(3)
            for o in (o for o, k in zip(obs, keep, strict=True) if k):
                res, jac, s = _linearize(o, T, offset2)
                s_inv = np.linalg.inv(s)
                info += jac.T @ s_inv @ jac
                grad += jac.T @ s_inv @ res
            try:
                step = np.linalg.solve(info, grad)
            except np.linalg.LinAlgError:
                break
            T = T + step
            T[2] = float(wrap_angle(T[2]))
            if np.abs(step).max() < 1e-12:
                break
        d2 = np.array(
            [
                res @ np.linalg.solve(s, res)
                for res, _, s in (_linearize(o, T, offset2) for o in obs)
            ]
        )
        new_keep = d2 <= cfg.gate
        if new_keep.sum() < 2 or (new_keep == keep).all():
            break
        keep = new_keep
    try:
        cov = np.linalg.inv(info)
        cov = 0.5 * (cov + cov.T)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    qk = q[keep]
    spread = float(np.sqrt(np.linalg.eigvalsh(np.cov(qk.T)).max())) if len(qk) > 1 else 0.0
    n = int(keep.sum())
    reasons = []
    if n < cfg.min_observations:
        reasons.append(f"{n} observations: need >= {cfg.min_observations}")
    if spread < cfg.min_spread:
        reasons.append(f"robot 2 moved {spread:.3f} m (spread): need >= {cfg.min_spread} m")
    heading_std = math.sqrt(cov[2, 2]) if np.isfinite(cov[2, 2]) and cov[2, 2] >= 0 else np.inf
    pos_std = (
        math.sqrt(max(np.linalg.eigvalsh(cov[:2, :2]).max(), 0.0))
        if np.isfinite(cov).all()
        else np.inf
    )
    if not heading_std <= cfg.max_heading_std:
        reasons.append(f"heading std {math.degrees(heading_std):.2f} deg too large")
    if not pos_std <= cfg.max_position_std:
        reasons.append(f"position std {pos_std:.3f} m too large")
    return FrameEstimate(T, cov, not reasons, n, len(obs) - n, spread, "; ".join(reasons) or "ok")


class FrameBootstrap:
    """Accumulates mutual observations until the transform is observable, then reports it."""

    def __init__(self, config: BootstrapConfig | None = None) -> None:
        self.config = config or BootstrapConfig()
        self.observations: list[MutualObservation] = []

    def add(self, obs: MutualObservation) -> None:
        self.observations.append(obs)
        del self.observations[: -self.config.max_observations]

    def add_detection(
        self, t: float, z: np.ndarray, R: np.ndarray, odom1: OdometryBuffer, odom2: OdometryBuffer
    ) -> None:
        """A detection at t, with both robots' odometry poses read from their buffers at t."""
        self.add(
            MutualObservation(
                t, np.asarray(z, float), np.asarray(R, float), odom1.pose_at(t), odom2.pose_at(t)
            )
        )

    def estimate(self) -> FrameEstimate:
        return solve_transform(self.observations, self.config)
