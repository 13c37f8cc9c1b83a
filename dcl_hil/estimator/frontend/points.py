"""Scan -> Cartesian points in the `laser` frame (REP 103: x forward, y left, angles CCW).

Points are put in angular order (the RPLIDAR measures clockwise, so measurement order runs
backwards in CCW angle) and invalid returns (0, NaN, inf, outside [range_min, range_max]) are
dropped; `adjacent` remembers where a dropped beam sat so segmentation can break there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dcl_hil.estimator.models import wrap_array
from dcl_hil.samples import Scan


@dataclass(frozen=True, slots=True)
class ScanPoints:
    """Valid returns of one scan in CCW angular order.

    `adjacent[k]` is True when points k and k+1 were neighbouring beams (no invalid beam between);
    `seam_adjacent` says the same for the last and first point across ±π.
    """

    angle: np.ndarray
    range: np.ndarray
    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    adjacent: np.ndarray
    seam_adjacent: bool
    n_beams: int

    def __len__(self) -> int:
        return len(self.range)


def scan_points(scan: Scan, range_min: float, range_max: float) -> ScanPoints:
    """Sort the beams by CCW angle, drop invalid ranges, convert to x, y."""
    angle = wrap_array(scan.angle)  # (−π, π]: a beam at exactly ±π sorts last
    rng = np.asarray(scan.range, dtype=float)
    t = np.asarray(scan.t, dtype=float)
    if t.shape != rng.shape:
        t = np.broadcast_to(t, rng.shape)
    order = np.argsort(angle, kind="stable")
    angle, rng, t = angle[order], rng[order], t[order]
    # comparisons with NaN are False (and silent)
    valid = np.isfinite(rng) & np.isfinite(angle) & (rng >= range_min) & (rng <= range_max)
    valid &= rng > 0.0
    pos = np.flatnonzero(valid)
    a, r = angle[pos], rng[pos]
    return ScanPoints(
        angle=a,
        range=r,
        x=r * np.cos(a),
        y=r * np.sin(a),
        t=t[pos],
        adjacent=pos[1:] - pos[:-1] == 1,
        seam_adjacent=bool(len(pos) > 1 and pos[0] == 0 and pos[-1] == len(rng) - 1),
        n_beams=len(rng),
    )
