"""EKF primitives shared by every filter: Joseph-form update, gating, health checks, accounting.

Every update gates on rᵀS⁻¹r with S⁻¹ from `inv_sym2` and applies the Joseph form (`joseph`, or
its block-sparse equivalent in `joint.py`), so CCL, DCL and the oracles take identical gate
decisions on identical data. Before a filter holds a new belief it asks `pose_ok`: Joseph form
is PSD on paper, but rounding is not, and a belief that fails the check is not taken (counted
"rejected", reason "covariance").
"""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dpotrf

KINDS = ("odometry", "landmark", "robot")
OUTCOMES = (
    "received",  # events handed to the method
    "fused",  # applied
    "gated",  # Mahalanobis distance above the gate
    "rejected",  # NaN/inf, bad R, zero range, … (never applied; one of validate.REASONS)
    "unused",  # the method ignores this kind (DR and landmarks, SL and robots, …)
    "unknown",  # landmark id or robot id not known to the method
    "late",  # older than the robot's filter time (dropped; odometry inputs are still adopted)
    "lost",  # DCL: the exchange did not complete (a message lost or too late: timeout)
    "busy",  # DCL: observer or observed robot had another exchange open
    "not_pd",  # the rebuilt joint prior was not positive definite (skipped)
)


@dataclass
class Accounting:
    """Counts per measurement kind and outcome, NIS values per kind (estimation.md §7.4), and
    per kind the reasons of the "rejected" (their sum is the "rejected" count)."""

    counts: dict[str, dict[str, int]] = field(
        default_factory=lambda: defaultdict(lambda: dict.fromkeys(OUTCOMES, 0))
    )
    nis: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    reasons: dict[str, dict[str, int]] = field(
        default_factory=lambda: defaultdict(lambda: defaultdict(int))
    )

    def count(self, kind: str, outcome: str) -> None:
        self.counts[kind][outcome] += 1

    def reject(self, kind: str, reason: str) -> None:
        self.counts[kind]["rejected"] += 1
        self.reasons[kind][reason] += 1

    def rejections(self) -> dict[str, dict[str, int]]:
        """{kind: {reason: n}} of the rejected events."""
        return {k: dict(v) for k, v in self.reasons.items() if v}

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {k: dict(v) for k, v in self.counts.items()}


@functools.cache
def identity(n: int) -> np.ndarray:
    """The n×n identity, read-only and built once (np.eye costs more than the 3×3 algebra)."""
    eye = np.eye(n)
    eye.setflags(write=False)
    return eye


def symmetrize(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def is_pd(P: np.ndarray) -> bool:
    """Finite and Cholesky-factorizable (LAPACK lets NaN through, so finiteness is checked).

    LAPACK's potrf on the lower triangle, called directly: the factorization
    `np.linalg.cholesky` runs, without its per-call checks, which dominate at 6×6. The
    arguments go by position (a, lower=1, clean=0): f2py's keyword parsing costs more than
    the 6×6 factorization."""
    return bool(np.isfinite(P).all()) and dpotrf(P, 1, 0)[1] == 0


# A Cholesky pivot must exceed this fraction of its diagonal entry: the belief is then PD with
# a margin far above rounding (condition number below ~1e12; real beliefs stay below ~1e6).
PD_RTOL = 1e-12


def pose_ok(x: np.ndarray, P: np.ndarray) -> bool:
    """A pose belief a filter may hold: x finite, the 3×3 P finite and positive definite.

    Sylvester's criterion on the upper triangle (P is stored symmetric), each leading minor
    above PD_RTOL of what the diagonal alone would give (the Cholesky pivots' margin, without
    the square roots): cheap enough to guard every prediction and update. NaN fails every
    comparison and inf makes a minor inf or NaN, so both fail.
    """
    x0, x1, x2 = x.tolist()
    (p00, p01, p02), (_, p11, p12), (_, _, p22) = P.tolist()
    m2 = p00 * p11 - p01 * p01
    m3 = p22 * m2 - p00 * p12 * p12 - p11 * p02 * p02 + 2.0 * p01 * p02 * p12
    return (
        0.0 < p00 < math.inf
        and PD_RTOL * p00 * p11 < m2 < math.inf
        and PD_RTOL * p22 * m2 < m3 < math.inf
        and math.isfinite(x0 + x1 + x2)
    )


def inv_sym2(S: np.ndarray) -> np.ndarray:
    """Inverse of the symmetrized 2×2 innovation covariance, ½(S + Sᵀ)⁻¹, in closed form.

    Every update has a 2-vector range–bearing residual; at this size the adjugate formula is
    several times cheaper than a LAPACK call. The result is exactly symmetric.
    """
    (a, b), (c, d) = S.tolist()
    i00, off, i11 = sym2_inverse(a, b, c, d)
    return np.array([[i00, off], [off, i11]])


def sym2_inverse(a: float, b: float, c: float, d: float) -> tuple[float, float, float]:
    """`inv_sym2` of S = [[a, b], [c, d]] on floats: the upper triangle of ½(S + Sᵀ)⁻¹."""
    b = 0.5 * (b + c)
    det = a * d - b * b
    return d / det, -b / det, a / det


def nis2(r: np.ndarray, S_inv: np.ndarray) -> float:
    """rᵀ S⁻¹ r for a 2-vector residual (S⁻¹ from `inv_sym2`)."""
    r0, r1 = r.tolist()
    (a, b), (_, d) = S_inv.tolist()
    return r0 * (a * r0 + b * r1) + r1 * (b * r0 + d * r1)


def passes_gate(d2: float, gate: float | None) -> bool:
    return math.isfinite(d2) and (gate is None or d2 <= gate)


def joseph(P: np.ndarray, K: np.ndarray, H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(I − KH) P (I − KH)ᵀ + K R Kᵀ, symmetrized: valid for any gain, PSD by construction."""
    A = identity(P.shape[0]) - K @ H
    return symmetrize(A @ P @ A.T + K @ R @ K.T)


def ekf_update(
    x: np.ndarray, P: np.ndarray, H: np.ndarray, r: np.ndarray, R: np.ndarray, gate: float | None
) -> tuple[np.ndarray, np.ndarray, float] | tuple[None, None, float]:
    """Dense EKF update of (x, P) with a 2-vector residual r: (x⁺, P⁺, NIS), or (None, None, NIS)
    if gated. A 3-state belief (one robot's pose) takes `_update_pose`, the same algebra."""
    if P.shape == (3, 3):
        return _update_pose(x, P, H, r, R, gate)
    PHt = P @ H.T
    S_inv = inv_sym2(H @ PHt + R)
    d2 = nis2(r, S_inv)
    if not passes_gate(d2, gate):
        return None, None, d2
    K = PHt @ S_inv
    return x + K @ r, joseph(P, K, H, R), d2


def _update_pose(x, P, H, r, R, gate):
    """`ekf_update` for a 3×3 P, written out on scalars: S = H P Hᵀ + R (symmetrized), gate on
    rᵀS⁻¹r, K = P Hᵀ S⁻¹, x⁺ = x + K r, P⁺ = A P Aᵀ + K R Kᵀ with A = I − K H (Joseph form).

    SL, NAIVE and DCL-LM make one such update per landmark sighting; at 3×3 numpy's per-call
    overhead is ~3× the arithmetic. P is symmetric (every filter stores it symmetrized), so its
    upper triangle is read, and P⁺'s upper triangle is computed and mirrored (exactly
    symmetric). Equal to the matrix form up to rounding (tested).
    """
    (p00, p01, p02), (_, p11, p12), (_, _, p22) = P.tolist()
    p = (p00, p01, p02, p11, p12, p22)
    h = H.tolist()
    Rl = np.asarray(R, dtype=float).tolist()
    u, v, (s00, s01, s11) = _innovation_cov(p, h, Rl)
    det = s00 * s11 - s01 * s01
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det  # S⁻¹
    e0, e1 = r.tolist()
    d2 = e0 * (i00 * e0 + i01 * e1) + e1 * (i01 * e0 + i11 * e1)
    if not passes_gate(d2, gate):
        return None, None, d2
    K = _pose_gain(u, v, (i00, i01, i11))
    q00, q01, q02, q11, q12, q22 = _joseph_pose(p, h, K, Rl)
    (k00, k01), (k10, k11), (k20, k21) = K
    x0, x1, x2 = x.tolist()
    x_new = np.array([x0 + k00 * e0 + k01 * e1, x1 + k10 * e0 + k11 * e1, x2 + k20 * e0 + k21 * e1])
    P_new = np.array([[q00, q01, q02], [q01, q11, q12], [q02, q12, q22]])
    return x_new, P_new, d2


def _innovation_cov(p, h, R):
    """P Hᵀ = [u v] (u for the range row of H, v for the bearing row) and S = H P Hᵀ + R as
    its upper triangle (s00, s01 symmetrized, s11); p is P's upper triangle, h and R lists."""
    p00, p01, p02, p11, p12, p22 = p
    (h00, h01, h02), (h10, h11, h12) = h
    (r00, r01), (r10, r11) = R
    u0 = p00 * h00 + p01 * h01 + p02 * h02
    u1 = p01 * h00 + p11 * h01 + p12 * h02
    u2 = p02 * h00 + p12 * h01 + p22 * h02
    v0 = p00 * h10 + p01 * h11 + p02 * h12
    v1 = p01 * h10 + p11 * h11 + p12 * h12
    v2 = p02 * h10 + p12 * h11 + p22 * h12
    s00 = h00 * u0 + h01 * u1 + h02 * u2 + r00
    s01 = 0.5 * ((h00 * v0 + h01 * v1 + h02 * v2 + r01) + (h10 * u0 + h11 * u1 + h12 * u2 + r10))
    s11 = h10 * v0 + h11 * v1 + h12 * v2 + r11
    return (u0, u1, u2), (v0, v1, v2), (s00, s01, s11)


def _pose_gain(u, v, S_inv):
    """K = P Hᵀ S⁻¹ (3×2, as rows) from P Hᵀ = [u v] and S⁻¹'s upper triangle."""
    i00, i01, i11 = S_inv
    (u0, u1, u2), (v0, v1, v2) = u, v
    return (
        (u0 * i00 + v0 * i01, u0 * i01 + v0 * i11),
        (u1 * i00 + v1 * i01, u1 * i01 + v1 * i11),
        (u2 * i00 + v2 * i01, u2 * i01 + v2 * i11),
    )


def _joseph_pose(p, h, K, R):
    """Upper triangle of P⁺ = A P Aᵀ + K R Kᵀ, A = I − K H, for the 3×3 P (upper triangle p)."""
    p00, p01, p02, p11, p12, p22 = p
    (h00, h01, h02), (h10, h11, h12) = h
    (r00, r01), (r10, r11) = R
    (k00, k01), (k10, k11), (k20, k21) = K
    a00 = 1.0 - (k00 * h00 + k01 * h10)
    a01 = -(k00 * h01 + k01 * h11)
    a02 = -(k00 * h02 + k01 * h12)
    a10 = -(k10 * h00 + k11 * h10)
    a11 = 1.0 - (k10 * h01 + k11 * h11)
    a12 = -(k10 * h02 + k11 * h12)
    a20 = -(k20 * h00 + k21 * h10)
    a21 = -(k20 * h01 + k21 * h11)
    a22 = 1.0 - (k20 * h02 + k21 * h12)
    # B = A P
    b00 = a00 * p00 + a01 * p01 + a02 * p02
    b01 = a00 * p01 + a01 * p11 + a02 * p12
    b02 = a00 * p02 + a01 * p12 + a02 * p22
    b10 = a10 * p00 + a11 * p01 + a12 * p02
    b11 = a10 * p01 + a11 * p11 + a12 * p12
    b12 = a10 * p02 + a11 * p12 + a12 * p22
    b20 = a20 * p00 + a21 * p01 + a22 * p02
    b21 = a20 * p01 + a21 * p11 + a22 * p12
    b22 = a20 * p02 + a21 * p12 + a22 * p22
    # C = K R
    c00, c01 = k00 * r00 + k01 * r10, k00 * r01 + k01 * r11
    c10, c11 = k10 * r00 + k11 * r10, k10 * r01 + k11 * r11
    c20, c21 = k20 * r00 + k21 * r10, k20 * r01 + k21 * r11
    # P⁺_ij = B_i· A_j· + C_i· K_j·, i ≤ j
    return (
        b00 * a00 + b01 * a01 + b02 * a02 + c00 * k00 + c01 * k01,
        b00 * a10 + b01 * a11 + b02 * a12 + c00 * k10 + c01 * k11,
        b00 * a20 + b01 * a21 + b02 * a22 + c00 * k20 + c01 * k21,
        b10 * a10 + b11 * a11 + b12 * a12 + c10 * k10 + c11 * k11,
        b10 * a20 + b11 * a21 + b12 * a22 + c10 * k20 + c11 * k21,
        b20 * a20 + b21 * a21 + b22 * a22 + c20 * k20 + c21 * k21,
    )
