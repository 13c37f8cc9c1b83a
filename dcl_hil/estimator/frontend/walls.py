"""Near-wall failures: detect them, never fuse them (paper §II-C, reference §6.1).

Two cases. (1) The cylinder is its own ABD segment but a foreign surface lies within
`near_wall_m` of its centre: the fit is ambiguous, so the detection is flagged. (2) The cylinder
sits closer to the wall than D_max and ABD merged it into the wall segment: such a merged
cylinder shows as a run of points bulging toward the sensor from the chord that spans it, and a
known-radius fit on that run locates it. Both come out as NEAR_WALL detections.
"""

from __future__ import annotations

import numpy as np

from dcl_hil.estimator.frontend.abd import Segmentation


def clearance(seg: Segmentation, centres: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """Distance from each centre (laser frame) to the nearest point off its own surface.

    Points within `surface` (R + 3σ_r) of a centre belong to that cylinder, wherever ABD put them.
    """
    if len(centres) == 0 or len(seg.x) == 0:
        return np.full(len(centres), np.inf)
    d = np.hypot(seg.x[None, :] - centres[:, :1], seg.y[None, :] - centres[:, 1:])
    return np.where(d <= surface[:, None], np.inf, d).min(axis=1)


def bulge_runs(
    seg: Segmentation,
    skip: np.ndarray,
    radius: float,
    sigma_r: float,
    min_sigma: float,
    n_min: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Runs [start, stop) of points bulging toward the sensor inside segments not in `skip`."""
    n = len(seg.x)
    if n == 0 or seg.step <= 0.0:
        empty = np.zeros(0, dtype=int)
        return empty, empty
    labels = seg.labels
    i = np.arange(n)
    half = np.arcsin(np.minimum(1.0, (radius + 3.0 * sigma_r) / seg.range))
    k = np.ceil(half / seg.step).astype(int) + 1
    lo, hi = i - k, i + k
    inside = (lo >= seg.start[labels]) & (hi < seg.stop[labels]) & ~skip[labels]
    lo, hi = np.clip(lo, 0, n - 1), np.clip(hi, 0, n - 1)
    ax, ay = seg.x[lo], seg.y[lo]
    ux, uy = seg.x[hi] - ax, seg.y[hi] - ay
    norm = np.hypot(ux, uy)
    norm = np.where(norm > 0.0, norm, 1.0)
    nx, ny = -uy / norm, ux / norm
    flip = np.where(nx * -ax + ny * -ay >= 0.0, 1.0, -1.0)  # normal toward the sensor
    dev = flip * (nx * (seg.x - ax) + ny * (seg.y - ay))
    flagged = inside & (dev > min_sigma * sigma_r)
    edges = np.diff(np.concatenate(([0], flagged.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    # runs never cross segments: a flagged point is ≥ k ≥ 1 points from both segment ends
    keep = (stops - starts) >= n_min
    return starts[keep], stops[keep]
