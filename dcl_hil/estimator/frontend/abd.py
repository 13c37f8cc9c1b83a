"""Adaptive Breakpoint Detector segmentation (Borges & Aldon 2004), with the seam join.

Two consecutive points split when their distance exceeds
    D_max = r_{n−1} · sin Δφ / sin(λ − Δφ) + 3σ_r
(the corrected paper eq. 9, reference §1.5 and §6.1). A dropped beam between two points, or an
angular step ≥ λ, always splits. If no break falls between the last and the first point across
±π, the last segment is joined to the first: the points are rotated so that every segment is a
contiguous run starting at a break.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dcl_hil.estimator.frontend.points import ScanPoints
from dcl_hil.estimator.models import TWO_PI


def abd_threshold(r_prev: np.ndarray, dphi: np.ndarray, lam: float, sigma_r: float) -> np.ndarray:
    """D_max of ABD; inf-free: steps with Δφ ≥ λ get −1 (always a break)."""
    dphi = np.asarray(dphi, dtype=float)
    denom = np.sin(lam - dphi)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.asarray(r_prev) * np.sin(dphi) / denom + 3.0 * sigma_r
    return np.where(denom > 0.0, d, -1.0)


def sorted_median(v: np.ndarray) -> float:
    """`np.median` of a finite 1-D array, by a sort: the same value, without np.median's
    overhead (and its slow partition on the few distinct angle steps of a scan)."""
    s = np.sort(v)
    k = len(s) // 2
    return float(s[k] if len(s) % 2 else (s[k - 1] + s[k]) / 2)


def _next(v: np.ndarray) -> np.ndarray:
    """v rolled by one: element k is v[k+1], the last is v[0]."""
    return np.concatenate((v[1:], v[:1]))


@dataclass(frozen=True, slots=True)
class Segmentation:
    """Points (rotated so segments are contiguous) and the segment runs [start, stop).

    `split_before[s]` is True when segment s begins at an ABD break against a valid neighbouring
    beam (point start−1, cyclically), False when it begins after a dropped beam or at the scan's
    open end; `split_after[s]` likewise for its end. Occlusion is only decidable at ABD breaks.
    """

    x: np.ndarray
    y: np.ndarray
    range: np.ndarray
    angle: np.ndarray
    t: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    split_before: np.ndarray
    split_after: np.ndarray
    step: float
    labels: np.ndarray  # segment index of every point

    @property
    def length(self) -> np.ndarray:
        return self.stop - self.start


def segment(points: ScanPoints, lam: float, sigma_r: float) -> Segmentation:
    """Split the points into ABD segments (vectorized)."""
    n = len(points)
    x, y, r, a = points.x, points.y, points.range, points.angle
    # pair k is (k, k+1) for k < n−1, and pair n−1 is the seam (n−1, 0)
    dphi = _next(a) - a
    back = dphi < 0.0  # only where the order wraps (the seam): elsewhere x % 2π is x itself
    dphi[back] %= TWO_PI
    dist = np.hypot(_next(x) - x, _next(y) - y)
    adjacent = np.concatenate((points.adjacent, [points.seam_adjacent]))
    if n < 2:
        adjacent = np.zeros(n, dtype=bool)
    split = dist > abd_threshold(r, dphi, lam, sigma_r)
    brk = ~adjacent | split
    step = sorted_median(dphi[adjacent]) if adjacent.any() else 0.0
    if n == 0:
        empty = np.zeros(0, dtype=int)
        return Segmentation(x, y, r, a, points.t, empty, empty, empty > 0, empty > 0, step, empty)
    # rotate so point 0 follows a break; a scan without any break is a closed ring, cut after
    # its farthest point so that no near object straddles the cut
    breaks = np.flatnonzero(brk)
    shift = int(breaks[-1] + 1) % n if len(breaks) else (int(np.argmax(r)) + 1) % n
    if not brk[n - 1]:
        rot = (np.arange(n) + shift) % n  # np.roll by −shift
        x, y, r, a, t = x[rot], y[rot], r[rot], a[rot], points.t[rot]
        brk, split, adjacent = brk[rot], split[rot], adjacent[rot]
    else:
        t = points.t
    # brk[k] now means "break between point k and point k+1 (cyclic)"; brk[n−1] closes the ring
    ends = np.flatnonzero(brk) + 1
    if len(ends) == 0 or ends[-1] != n:
        ends = np.append(ends, n)
    starts = np.concatenate(([0], ends[:-1]))
    split_after = split[ends - 1] & adjacent[ends - 1]
    split_before = np.concatenate((split_after[-1:], split_after[:-1]))
    labels = np.repeat(np.arange(len(starts)), ends - starts)
    return Segmentation(x, y, r, a, t, starts, ends, split_before, split_after, step, labels)
