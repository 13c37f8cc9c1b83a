"""Near-wall failures: detect them, never fuse them (paper §II-C, reference §6.1).

Two cases. (1) The cylinder is its own ABD segment but a foreign surface lies within
`near_wall_m` of its centre: the fit is ambiguous, so the detection is flagged. (2) The cylinder
sits closer to the wall than D_max and ABD merged it into the wall segment: such a merged
cylinder shows as a run of points bulging toward the sensor from the chord that spans it, and a
known-radius fit on that run locates it. Both come out as NEAR_WALL detections.
"""

from __future__ import annotations

import math

import numpy as np

from dcl_hil.estimator.frontend.abd import Segmentation, sorted_median


def clearance(seg: Segmentation, centres: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """Distance from each centre (laser frame) to the nearest point off its own surface.

    Points within `surface` (R + 3σ_r) of a centre belong to that cylinder, wherever ABD put them.
    """
    if len(centres) == 0 or len(seg.x) == 0:
        return np.full(len(centres), np.inf)
    dx, dy = seg.x[None, :] - centres[:, :1], seg.y[None, :] - centres[:, 1:]
    d2 = dx * dx + dy * dy  # squared: a square root per point costs more than the rest
    d2[d2 <= (surface * surface)[:, None]] = np.inf
    return np.sqrt(np.minimum.reduce(d2, axis=1))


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
    lo = np.maximum(i - k, seg.start[labels])
    hi = np.minimum(i + k, seg.stop[labels] - 1)
    inside = (lo < i) & (hi > i) & ~skip[labels]
    ax, ay = seg.x[lo], seg.y[lo]
    ux, uy = seg.x[hi] - ax, seg.y[hi] - ay
    norm = np.hypot(ux, uy)
    norm = np.where(norm > 0.0, norm, 1.0)
    nx, ny = -uy / norm, ux / norm
    flip = np.where(nx * -ax + ny * -ay >= 0.0, 1.0, -1.0)  # normal toward the sensor
    dev = flip * (nx * (seg.x - ax) + ny * (seg.y - ay))
    flagged = inside & (dev > min_sigma * sigma_r)
    padded = np.zeros(n + 2, dtype=bool)
    padded[1:-1] = flagged
    changes = np.flatnonzero(padded[1:] != padded[:-1])  # a run's start, then its stop, ...
    starts, stops = changes[0::2], changes[1::2]
    # runs never cross segments: a flagged point has a neighbour on both sides in its segment
    keep = (stops - starts) >= n_min
    return starts[keep], stops[keep]


def end_arcs(
    seg: Segmentation, skip: np.ndarray, radius: float, n_min: int
) -> tuple[np.ndarray, np.ndarray]:
    """Tails [start, stop) where a cylinder merged with the wall on one side only.

    At a segment end that is an ABD break toward a farther neighbour, the last points may be a
    cylinder whose other side touches the wall: take as many points as a cylinder of `radius` at
    that range spans.
    """
    n = len(seg.x)
    if n == 0 or seg.step <= 0.0:
        empty = np.zeros(0, dtype=int)
        return empty, empty
    first, last = seg.start, seg.stop - 1
    near_start = seg.split_before & (seg.range[first] < seg.range[(first - 1) % n])
    near_end = seg.split_after & (seg.range[last] < seg.range[seg.stop % n])
    # points a cylinder spans when its near surface is at range r: 2·asin(R/(r + R)) / step
    r_ends = seg.range[np.concatenate((first, last))]
    span = 2.0 * np.arcsin(np.minimum(1.0, radius / (r_ends + radius))) / seg.step
    k = np.floor(span).astype(int)
    k_start, k_end = k[: len(first)], k[len(first) :]
    long_enough = seg.length > np.maximum(k_start, k_end) + n_min
    ok_s = near_start & ~skip & long_enough & (k_start >= n_min)
    ok_e = near_end & ~skip & long_enough & (k_end >= n_min)
    starts = np.concatenate((first[ok_s], seg.stop[ok_e] - k_end[ok_e]))
    stops = np.concatenate((first[ok_s] + k_start[ok_s], seg.stop[ok_e]))
    return starts, stops


def _scatter(v: np.ndarray) -> np.ndarray:
    """`np.cov(v, bias=True)` of a (2, n) array, without np.cov's argument handling."""
    v = v - (np.add.reduce(v, axis=1) / v.shape[1])[:, None]  # v.mean(axis=1)
    c = np.dot(v, v.T)
    c *= 1.0 / v.shape[1]
    return c


def _smallest_eigen(c: np.ndarray) -> tuple[float, tuple[float, float]]:
    """Smallest eigenvalue of a symmetric 2×2 matrix and its unit eigenvector, in closed form
    (np.linalg.eigh costs more than the whole rest of a flank test)."""
    p, q, s = float(c[0, 0]), float(c[0, 1]), float(c[1, 1])
    lam = 0.5 * (p + s) - math.hypot(0.5 * (p - s), q)
    # (q, λ − p) and (λ − s, q) both solve (C − λI)v = 0; take the better conditioned one
    v = (q, lam - p) if abs(lam - p) >= abs(lam - s) else (lam - s, q)
    norm = math.hypot(*v)
    return lam, (v[0] / norm, v[1] / norm) if norm > 0.0 else (1.0, 0.0)


def on_straight_wall(
    seg: Segmentation,
    start: np.ndarray,
    stop: np.ndarray,
    flank: int,
    sigma_r: float,
    min_sigma: float,
) -> np.ndarray:
    """Keep runs whose flanking points (up to `flank` each side, same segment) lie on one line
    (RMS ≤ 2σ_r) with the run standing out toward the sensor by > min_sigma·σ_r (median).

    A convex corner or a box face end also bulges, but its flanks are two lines or the run lies
    on the flank line; a cylinder against a straight wall has one line through both flanks.
    """
    keep = np.zeros(len(start), dtype=bool)
    labels = seg.labels
    for j, (a, b) in enumerate(zip(start, stop, strict=True)):
        s = labels[a]
        lo, hi = max(seg.start[s], a - flank), min(seg.stop[s], b + flank)
        fx = np.concatenate((seg.x[lo:a], seg.x[b:hi]))
        fy = np.concatenate((seg.y[lo:a], seg.y[b:hi]))
        if len(fx) < 3:
            continue
        mx, my = np.add.reduce(fx) / len(fx), np.add.reduce(fy) / len(fy)  # fx.mean(), cheaper
        lam, normal = _smallest_eigen(_scatter(np.array([fx - mx, fy - my])))
        if normal[0] * -mx + normal[1] * -my < 0.0:
            normal = (-normal[0], -normal[1])  # toward the sensor
        dev = (seg.x[a:b] - mx) * normal[0] + (seg.y[a:b] - my) * normal[1]
        keep[j] = math.sqrt(max(lam, 0.0)) <= 2.0 * sigma_r and sorted_median(dev) > (
            min_sigma * sigma_r
        )
    return keep
