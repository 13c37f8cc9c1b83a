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
2. refinement: Gauss–Newton on the range–bearing residuals weighted by R_k⁻¹; fixes whose
   residual, with their own odometry covariance added, falls beyond the χ²₂ gate are dropped
   and the fit redone; then the kept set must pass a χ² test (Σ d²_k ≤ χ²_{2n−3} at
   `consistency`, 99 %): a set that fails it is explained by no single transform (a wrong
   association, or fixes that pulled the fit so far that none passes the gate), so the one fix
   whose removal best explains the misfit is dropped if the rest then pass, else the estimate is
   marked `inconsistent` and never ready;
3. covariance: the measurement part (Σ J_kᵀR_k⁻¹J_k)⁻¹ plus the odometry part, propagating both
   robots' dead-reckoning covariances Σa_k, Σb_k (caller-supplied, odometry frames) as a random
   walk, i.e. correlated across fixes (treating them as independent was measured 3× optimistic).

Observability. One fix gives robot 2's position but leaves ψ free: the heading comes from
robot 2's *own* displacement between fixes, seen in both frames. So it needs ≥ 2 fixes at
distinct robot-2 odometry positions (robot 2 must translate; robot 1's motion alone does not
help; robot 2 turning on the spot helps only through a non-zero c2), and ψ's std is about
σ_point/(spread·√n), spread being the RMS distance of robot 2's odometry positions from their
mean. `ready` requires n ≥ min_observations, robot-2 spread ≥ min_spread, consistent fixes and
std(ψ) and the std of robot 2's mapped position at the latest fix below their limits (t itself
depends on where O2's origin lies); `reason` says which condition is missing.

Use: feed fixes (`FrameBootstrap.add` / `add_detection`) until `estimate().ready`; then start
robot 2's filter in O1 at `estimate.apply(pose2, cov2)` and keep feeding it robot 2's odometry
increments (frame-free), so every filter runs in one common frame from there on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.chi2 import chi2_ppf
from dcl_hil.estimator.models import wrap
from dcl_hil.estimator.sync import OdometryBuffer

CHI2_2DOF_99 = 9.210340371976182
CONSISTENCY_99 = 0.99
LEAVE_ONE_OUT = 8  # refits tried for one wrong association: the fixes with the largest d²


def rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True, slots=True)
class BootstrapConfig:
    """Readiness limits and the robot-2 cylinder offset c2 (in robot 2's base_link).

    `gate`: per fix, χ²₂ at 99 % of its residual against R plus its own odometry covariance;
    `consistency`: the confidence of the χ²_{2n−3} test of the kept fixes as a set (a
    consistent set is refused with probability 1 − consistency; the correlated odometry makes the
    sum run below χ²_{2n−3}, so the true rate is lower). Both come from the noise models the fixes
    carry, not from any data set."""

    min_observations: int = 3
    min_spread: float = 0.1
    max_heading_std: float = math.radians(3.0)
    max_position_std: float = 0.1
    gate: float = CHI2_2DOF_99
    consistency: float = CONSISTENCY_99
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
        if not 0.0 < self.consistency < 1.0:
            raise ConfigError("frames.consistency", f"{self.consistency!r} must be in (0, 1)")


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
    used: tuple[int, ...] = ()  # indices of the fixes the fit kept (the gate dropped the others)
    inconsistent: str = ""  # why the kept fixes do not fit one transform ("" if they do)

    def apply(self, pose2: np.ndarray, cov2: np.ndarray | None = None):
        """Robot 2's O2 pose expressed in O1, with covariance (transform's plus the pose's)."""
        pose, j_t, j_b = _mapped(self.transform, pose2)
        cov = j_t @ self.cov @ j_t.T
        if cov2 is not None:
            cov = cov + j_b @ cov2 @ j_b.T
        return pose, 0.5 * (cov + cov.T)


def _mapped(transform: np.ndarray, pose2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """T ∘ pose2 and its Jacobians with respect to T and to pose2."""
    tx, ty, psi = transform
    r = rot(psi)
    p2 = np.asarray(pose2, dtype=float)
    pose = np.array([*(r @ p2[:2] + np.array([tx, ty])), wrap(p2[2] + psi)])
    j_t = np.eye(3)
    j_t[:2, 2] = np.array([[0.0, -1.0], [1.0, 0.0]]) @ r @ p2[:2]
    j_b = np.eye(3)
    j_b[:2, :2] = r
    return pose, j_t, j_b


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
    """Residual (2,), Jacobians wrt T (2, 3), robot 1's pose (2, 3), robot 2's O2 pose (2, 3)."""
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
    h1 = np.hstack([-hp, np.array([[0.0], [-1.0]])])
    h2 = np.hstack([hp @ r_psi, (hp @ r_psi @ perp @ rot(o.pose2[2]) @ offset2)[:, None]])
    res = o.z - h
    res[1] = wrap(res[1])
    return res, jac, h1, h2


def _gauss_newton(obs, T, offset2, iterations):
    """Weighted by the measurement R only; returns T and the information Σ JᵀR⁻¹J."""
    info = np.zeros((3, 3))
    for _ in range(iterations):
        info, grad = np.zeros((3, 3)), np.zeros(3)
        for o in obs:
            res, jac, _, _ = _linearize(o, T, offset2)
            w = np.linalg.inv(o.R)
            info += jac.T @ w @ jac
            grad += jac.T @ w @ res
        try:
            step = np.linalg.solve(info, grad)
        except np.linalg.LinAlgError:
            break
        T = T + step
        T[2] = wrap(T[2])
        if np.abs(step).max() < 1e-12:
            break
    return T, info


def _covariance(obs, T, offset2, info):
    """Cov(T): measurement part info⁻¹ plus the odometry part, with dead-reckoning errors as a
    random walk, Cov(e_j, e_k) = Σ_min(j,k) (fixes in time order; the heading-to-position coupling
    between fixes is neglected). With increments ΔΣ_m and suffix sums S_m = Σ_{j≥m} B_j of the
    sensitivities B_j = −info⁻¹J_jᵀR_j⁻¹[H_a,j H_b,j], the double sum is Σ_m S_m ΔΣ_m S_mᵀ: O(n).
    """
    info_inv = np.linalg.inv(info)
    sens, covs = _sensitivities(obs, T, offset2, info_inv)
    suffix = np.cumsum(sens[::-1], axis=0)[::-1]
    incr = np.diff(covs, axis=0, prepend=np.zeros((1, 6, 6)))
    cov = info_inv + np.einsum("mij,mjk,mlk->il", suffix, incr, suffix)
    return 0.5 * (cov + cov.T)


def _sensitivities(obs, T, offset2, info_inv) -> tuple[np.ndarray, np.ndarray]:
    """Per fix in time order: ∂T̂/∂(pose1, pose2) (3×6) and blkdiag(Σa_k, Σb_k) (6×6)."""
    sens, covs = [], []
    for o in sorted(obs, key=lambda o: o.t):
        _, jac, h1, h2 = _linearize(o, T, offset2)
        sens.append(-info_inv @ jac.T @ np.linalg.inv(o.R) @ np.hstack([h1, h2]))
        c = np.zeros((6, 6))
        c[:3, :3], c[3:, 3:] = o.cov1, o.cov2
        covs.append(c)
    return np.array(sens), np.array(covs)


def _marginal_d2(o: MutualObservation, T, offset2) -> float:
    """Gate statistic of one fix with its own odometry covariance."""
    res, _, h1, h2 = _linearize(o, T, offset2)
    s = o.R + h1 @ o.cov1 @ h1.T + h2 @ o.cov2 @ h2.T
    return float(res @ np.linalg.solve(s, res))


def _select(obs: list[MutualObservation], keep: np.ndarray) -> list[MutualObservation]:
    return [o for o, k in zip(obs, keep, strict=True) if k]


def _gated_fit(obs, keep, T, offset2, cfg):
    """Gauss–Newton on the kept fixes, dropping those beyond the per-fix gate and refitting."""
    for _ in range(3):
        T, info = _gauss_newton(_select(obs, keep), T, offset2, cfg.iterations)
        new_keep = np.array([_marginal_d2(o, T, offset2) <= cfg.gate for o in obs])
        if new_keep.sum() < 2 or (new_keep == keep).all():
            break
        keep = new_keep
    return T, info, keep


def _worst(obs, keep, T, offset2, count: int) -> np.ndarray:
    """Indices of the `count` kept fixes with the largest d² (a wrong association is among them
    unless it pulled the fit onto itself, and then the whole set fails anyway)."""
    kept = np.flatnonzero(keep)
    d2 = np.array([_marginal_d2(obs[k], T, offset2) for k in kept])
    return kept[np.argsort(d2)[::-1][:count]]


def _consistency(obs, keep, T, offset2, cfg) -> tuple[float, float]:
    """Σ d²_k of the kept fixes (each against R_k plus its own odometry covariance) and the
    χ²_{2n−3} quantile at `cfg.consistency`. The fixes' odometry errors are correlated (a
    random walk) and the common part is absorbed by T̂, so the sum runs below a χ²_{2n−3}: the
    test is conservative (it refuses only sets that no single transform explains)."""
    kept = _select(obs, keep)
    stat = sum(_marginal_d2(o, T, offset2) for o in kept)
    return stat, float(chi2_ppf(cfg.consistency, max(2 * len(kept) - 3, 1)))


def solve_transform(
    obs: list[MutualObservation], config: BootstrapConfig | None = None
) -> FrameEstimate:
    """Closed-form start, gated Gauss–Newton refinement, covariance and readiness (see module)."""
    cfg = config or BootstrapConfig()
    offset2 = np.asarray(cfg.offset2, dtype=float)
    if len(obs) < 2:
        reason = f"{len(obs)} observation(s): need >= {cfg.min_observations}"
        return FrameEstimate(
            np.full(3, np.nan), np.full((3, 3), np.inf), False, len(obs), 0, 0.0, reason
        )
    m, q = _points(obs, offset2)
    T = _procrustes(m, q, 1.0 / np.array([o.R[0, 0] + o.z[0] ** 2 * o.R[1, 1] for o in obs]))
    keep = np.ones(len(obs), dtype=bool)
    T, info, keep = _gated_fit(obs, keep, T, offset2, cfg)
    stat, limit = _consistency(obs, keep, T, offset2, cfg)
    if stat > limit and keep.sum() > 2:  # one wrong association: drop the fix that explains it
        tries = []
        for k in _worst(obs, keep, T, offset2, LEAVE_ONE_OUT):
            without = keep.copy()
            without[k] = False
            t_k, info_k = _gauss_newton(_select(obs, without), T, offset2, cfg.iterations)
            tries.append((_consistency(obs, without, t_k, offset2, cfg), t_k, info_k, without))
        (stat_k, limit_k), t_k, info_k, without = min(tries, key=lambda c: c[0][0] / c[0][1])
        if stat_k <= limit_k:
            stat, limit, T, info, keep = stat_k, limit_k, t_k, info_k, without
    dof = 2 * int(keep.sum()) - 3
    inconsistent = (
        f"fixes inconsistent with one transform: chi2 {stat:.1f} > {limit:.1f} "
        f"({dof} dof, {100 * cfg.consistency:g} %)"
        if stat > limit
        else ""
    )
    used = _select(obs, keep)
    eig = np.linalg.eigvalsh(info)
    if eig.min() <= 1e-12 * max(eig.max(), 1e-300):
        cov = np.full((3, 3), np.inf)  # ψ (or more) unobservable from these fixes
    else:
        cov = _covariance(used, T, offset2, info)
    qk = q[keep]
    spread = float(np.sqrt(np.mean(np.sum((qk - qk.mean(0)) ** 2, axis=1))))
    n = len(used)
    reasons = []
    if n < cfg.min_observations:
        reasons.append(f"{n} observations: need >= {cfg.min_observations}")
    if spread < cfg.min_spread:
        reasons.append(f"robot 2 moved {spread:.3f} m (spread): need >= {cfg.min_spread} m")
    if inconsistent:
        reasons.append(inconsistent)
    kept = tuple(int(k) for k in np.flatnonzero(keep))
    estimate = FrameEstimate(T, cov, False, n, len(obs) - n, spread, "", kept, inconsistent)
    finite = bool(np.isfinite(cov).all())
    heading_std = math.sqrt(max(cov[2, 2], 0.0)) if finite else math.inf
    # t itself depends on where O2's origin is; judge robot 2's mapped position instead
    latest = max(used, key=lambda o: o.t)
    pos_cov = estimate.apply(latest.pose2)[1][:2, :2] if finite else None
    pos_std = math.sqrt(max(np.linalg.eigvalsh(pos_cov).max(), 0.0)) if finite else math.inf
    if not heading_std <= cfg.max_heading_std:
        reasons.append(f"heading std {math.degrees(heading_std):.2f} deg too large")
    if not pos_std <= cfg.max_position_std:
        reasons.append(f"robot 2 position std {pos_std:.3f} m too large")
    return replace(estimate, ready=not reasons, reason="; ".join(reasons) or "ok")


def into_reference(
    obs: list[MutualObservation],
    estimate: FrameEstimate,
    pose2: np.ndarray,
    cov2: np.ndarray,
    config: BootstrapConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robot 2's O2 belief (pose2, cov2) at a time t no earlier than the fixes, moved into O1:
    its pose, covariance and cross-covariance Σ_12 with robot 1's belief at t.

    T̂'s error depends on both robots' dead-reckoning errors at the fixes, and under the same
    random-walk model as `_covariance` those are correlated with the errors at t
    (Cov(δ_k, δ(t)) = blkdiag(Σa_k, Σb_k)). So with X = Σ_k ∂T̂/∂δ_k · blkdiag(Σa_k, Σb_k):
    Σ_22 = J_T Cov(T̂) J_Tᵀ + J_b Σ_b J_bᵀ + J_T X_b J_bᵀ + (…)ᵀ and Σ_12 = X_aᵀ J_Tᵀ. Treating
    the mapped belief as independent of robot 1's would make the first joint update overconfident.
    """
    cfg = config or BootstrapConfig()
    offset2 = np.asarray(cfg.offset2, dtype=float)
    used = [obs[k] for k in estimate.used]
    info = np.zeros((3, 3))
    for o in used:
        jac = _linearize(o, estimate.transform, offset2)[1]
        info += jac.T @ np.linalg.inv(o.R) @ jac
    sens, covs = _sensitivities(used, estimate.transform, offset2, np.linalg.inv(info))
    X = np.einsum("mij,mjk->ik", sens, covs)  # Cov(T̂, (δ1(t), δ2(t))), 3×6
    pose, j_t, j_b = _mapped(estimate.transform, pose2)
    cross_b = j_t @ X[:, 3:] @ j_b.T
    cov = j_t @ estimate.cov @ j_t.T + j_b @ np.asarray(cov2) @ j_b.T + cross_b + cross_b.T
    return pose, 0.5 * (cov + cov.T), X[:, :3].T @ j_t.T


def relative_readiness(
    estimate: FrameEstimate,
    pose1: np.ndarray,
    cov1: np.ndarray,
    pose2: np.ndarray,
    cov2: np.ndarray,
    cross: np.ndarray,
    config: BootstrapConfig | None = None,
) -> str:
    """Readiness judged on robot 2's pose *relative to* robot 1, in robot 1's body frame
    ("" when ready, else why not).

    `estimate.ready` bounds robot 2's mapped pose in O1, which can never be better than robot 1's
    own pose in O1 (nor, at range, than its heading): a reference robot that only dead-reckons
    would never let anyone align. What a joint filter needs is the pair's relative pose
    (R(θ1)ᵀ(p2 − p1), θ2 − θ1), with the joint covariance [[cov1, cross], [crossᵀ, cov2]] (pose2,
    cov2, cross as `into_reference` gives them); count and spread are judged as before.
    """
    cfg = config or BootstrapConfig()
    reasons = []
    if estimate.n_used < cfg.min_observations:
        reasons.append(f"{estimate.n_used} observations: need >= {cfg.min_observations}")
    if estimate.spread < cfg.min_spread:
        reasons.append(
            f"robot 2 moved {estimate.spread:.3f} m (spread): need >= {cfg.min_spread} m"
        )
    if estimate.inconsistent:
        reasons.append(estimate.inconsistent)
    joint = np.block([[np.asarray(cov1), cross], [np.asarray(cross).T, np.asarray(cov2)]])
    if not np.isfinite(joint).all():
        return "; ".join([*reasons, "heading unobservable from these fixes"])
    r1t = rot(pose1[2]).T
    d = np.asarray(pose2[:2]) - np.asarray(pose1[:2])
    jac = np.zeros((3, 6))
    jac[:2, :2], jac[:2, 3:5] = -r1t, r1t
    jac[:2, 2] = np.array([[0.0, 1.0], [-1.0, 0.0]]) @ r1t @ d  # ∂R(θ1)ᵀd/∂θ1
    jac[2, 2], jac[2, 5] = -1.0, 1.0
    rel = jac @ joint @ jac.T
    heading_std = math.sqrt(max(rel[2, 2], 0.0))
    pos_std = math.sqrt(max(np.linalg.eigvalsh(rel[:2, :2]).max(), 0.0))
    if not heading_std <= cfg.max_heading_std:
        reasons.append(f"relative heading std {math.degrees(heading_std):.2f} deg too large")
    if not pos_std <= cfg.max_position_std:
        reasons.append(f"relative position std {pos_std:.3f} m too large")
    return "; ".join(reasons)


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
