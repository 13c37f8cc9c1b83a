"""The plain trajectory record the bag writer and the plots take (TUM export takes t, pose)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """Planar poses over time: t (K,) [s], pose (K, 3) = x, y, θ, optional cov (K, 3, 3) and
    twist (K, 2) = v [m/s], ω [rad/s] in the body frame."""

    t: np.ndarray
    pose: np.ndarray
    cov: np.ndarray | None = None
    twist: np.ndarray | None = None

    def __post_init__(self) -> None:
        k = len(self.t)
        if np.shape(self.pose) != (k, 3):
            raise ValueError(f"pose must have shape ({k}, 3), got {np.shape(self.pose)}")
        if self.cov is not None and np.shape(self.cov) != (k, 3, 3):
            raise ValueError(f"cov must have shape ({k}, 3, 3), got {np.shape(self.cov)}")
        if self.twist is not None and np.shape(self.twist) != (k, 2):
            raise ValueError(f"twist must have shape ({k}, 2), got {np.shape(self.twist)}")
