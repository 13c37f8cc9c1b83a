"""Typed front-end output: one `Detection` per cylinder-like arc, and a per-scan summary."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class DetectionStatus(enum.Enum):
    """Why a detection may or may not be fused."""

    OK = "ok"
    OCCLUDED = "occluded"  # an arc end is hidden by a nearer object: truncated fit, not fused
    OCCLUDED_INFLATED = "occluded_inflated"  # same, fused with an inflated covariance
    NEAR_WALL = "near_wall"  # a foreign surface within near_wall_m of the centre: not fused

    @property
    def fusable(self) -> bool:
        return self in (DetectionStatus.OK, DetectionStatus.OCCLUDED_INFLATED)


@dataclass(frozen=True, slots=True)
class Detection:
    """A fitted cylinder in robot 1's `base_link` frame.

    `t` is the time of the arc's middle beam; (`range`, `bearing`) the measurement z with its
    covariance `R` (2×2, range m², bearing rad²); `centre`/`centre_cov` the same in Cartesian form.
    `cls`/`radius` the cylinder class whose known-radius fit was used. Fit quality: `n_points`,
    `rms` (known-radius residual, m), `iav_mean`/`iav_std` [rad], `free_radius` (Taubin, m),
    `line_rms` (m); NaN where not computed. `target` and `d2` are set by association.
    """

    t: float
    range: float
    bearing: float
    R: np.ndarray
    centre: np.ndarray
    centre_cov: np.ndarray
    cls: str
    radius: float
    status: DetectionStatus
    n_points: int
    rms: float
    iav_mean: float = float("nan")
    iav_std: float = float("nan")
    free_radius: float = float("nan")
    line_rms: float = float("nan")
    clearance: float = float("inf")
    target: str | None = None
    d2: float = float("nan")

    @property
    def z(self) -> np.ndarray:
        return np.array([self.range, self.bearing])

    @property
    def fusable(self) -> bool:
        return self.status.fusable


@dataclass(frozen=True, slots=True)
class ScanDetections:
    """All detections of one scan plus the accounting of everything rejected on the way."""

    stamp: float
    detections: tuple[Detection, ...]
    counts: dict[str, int] = field(default_factory=dict)
