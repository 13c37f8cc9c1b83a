"""EKF primitives shared by every filter: Joseph-form update, gating, input checks, accounting.

Every update goes through `gate_and_gain` + `joseph` (or their block-sparse equivalents in
`joint.py`), so CCL, DCL and the oracles take identical gate decisions on identical data.
"""

from __future__ import annotations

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


def symmetrize(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def valid_R(R: np.ndarray) -> bool:
    """2×2, finite, symmetric positive definite."""
    R = np.asarray(R, dtype=float)
    if R.shape != (2, 2) or not np.all(np.isfinite(R)) or abs(R[0, 1] - R[1, 0]) > 1e-12:
        return False
    return R[0, 0] > 0.0 and R[0, 0] * R[1, 1] - R[0, 1] * R[1, 0] > 0.0


def is_pd(P: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return False
    return True


def mahalanobis(r: np.ndarray, S: np.ndarray) -> float:
    return float(r @ np.linalg.solve(S, r))


def passes_gate(d2: float, gate: float | None) -> bool:
    return math.isfinite(d2) and (gate is None or d2 <= gate)


def joseph(P: np.ndarray, K: np.ndarray, H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(I − KH) P (I − KH)ᵀ + K R Kᵀ, symmetrized: valid for any gain, PSD by construction."""
    A = np.eye(P.shape[0]) - K @ H
    return symmetrize(A @ P @ A.T + K @ R @ K.T)


def ekf_update(
    x: np.ndarray, P: np.ndarray, H: np.ndarray, r: np.ndarray, R: np.ndarray, gate: float | None
) -> tuple[np.ndarray, np.ndarray, float] | tuple[None, None, float]:
    """Dense EKF update of (x, P) with residual r: (x⁺, P⁺, NIS), or (None, None, NIS) if gated."""
    PHt = P @ H.T
    S = symmetrize(H @ PHt + R)
    d2 = mahalanobis(r, S)
    if not passes_gate(d2, gate):
        return None, None, d2
    K = np.linalg.solve(S, PHt.T).T
    return x + K @ r, joseph(P, K, H, R), d2
