"""EKF primitives shared by every filter: Joseph-form update, gating, input checks, accounting.

Every update gates on rᵀS⁻¹r with S⁻¹ from `inv_sym2` and applies the Joseph form (`joseph`, or
its block-sparse equivalent in `joint.py`), so CCL, DCL and the oracles take identical gate
decisions on identical data.
"""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

KINDS = ("odometry", "landmark", "robot")
OUTCOMES = (
    "received",  # events handed to the method
    "fused",  # applied
    "gated",  # Mahalanobis distance above the gate
    "rejected",  # NaN/inf, non-positive-definite R, zero range, … (never applied)
    "unused",  # the method ignores this kind (DR and landmarks, SL and robots, …)
    "unknown",  # landmark id or robot id not known to the method
    "late",  # older than the robot's filter time (dropped; odometry inputs are still adopted)
    "lost",  # DCL: the exchange did not complete (a message lost or too late: timeout)
    "busy",  # DCL: observer or observed robot had another exchange open
    "not_pd",  # the rebuilt joint prior was not positive definite (skipped)
)


@dataclass
class Accounting:
    """Counts per measurement kind and outcome, NIS values per kind (estimation.md §7.4)."""

    counts: dict[str, dict[str, int]] = field(
        default_factory=lambda: defaultdict(lambda: dict.fromkeys(OUTCOMES, 0))
    )
    nis: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))

    def count(self, kind: str, outcome: str) -> None:
        self.counts[kind][outcome] += 1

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


def finite(*values: float) -> bool:
    return all(map(math.isfinite, values))


def valid_R(R: np.ndarray) -> bool:
    """2×2, finite, symmetric positive definite."""
    R = np.asarray(R, dtype=float)
    if R.shape != (2, 2):
        return False
    (a, b), (c, d) = R.tolist()
    if not finite(a, b, c, d) or abs(b - c) > 1e-12:
        return False
    return a > 0.0 and a * d - b * c > 0.0


def is_pd(P: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return False
    return True


def inv_sym2(S: np.ndarray) -> np.ndarray:
    """Inverse of the symmetrized 2×2 innovation covariance, ½(S + Sᵀ)⁻¹, in closed form.

    Every update has a 2-vector range–bearing residual; at this size the adjugate formula is
    several times cheaper than a LAPACK call. The result is exactly symmetric.
    """
    (a, b), (c, d) = S.tolist()
    b = 0.5 * (b + c)
    det = a * d - b * b
    off = -b / det
    return np.array([[d / det, off], [off, a / det]])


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
    if gated."""
    PHt = P @ H.T
    S_inv = inv_sym2(H @ PHt + R)
    d2 = nis2(r, S_inv)
    if not passes_gate(d2, gate):
        return None, None, d2
    K = PHt @ S_inv
    return x + K @ r, joseph(P, K, H, R), d2
