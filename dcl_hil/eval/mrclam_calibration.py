"""Measurement-noise calibration of a MRCLAM dataset against its ground truth (estimation.md §6.4,
§9.3): range–bearing residuals of every measurement, per kind (landmark, robot).

For each kind: σ_r(ρ) = a + b·ρ by least squares on the binned RMS range residual (the camera's
range error grows with range), the RMS bearing residual, and the lag-1 correlation of successive
normalized residuals of the same (observer, target) within 1 s. Those correlations are high
(≈0.95 for range, ≈0.64 for bearing on dataset 6: a barcode seen from a similar place is mis-ranged
the same way), and a filter that treats them as independent is overconfident. `inflated()`
multiplies each variance by the AR(1) factor (1+ρ₁)/(1−ρ₁), the ratio of the long-run to the
one-sample variance of the mean of an AR(1) sequence, so the filter is told the information the
measurements really carry. Nothing here looks at any filter's output.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from dcl_hil.datasets.mrclam import MrclamDataset, groundtruth_at
from dcl_hil.estimator.models import wrap_array

INLIER_RANGE = 1.0  # m, as in estimation.md §9.3
INLIER_BEARING = 0.3  # rad
BINS = (0.0, 2.0, 3.0, 4.0, 6.0, 9.0)


@dataclass(frozen=True)
class KindNoise:
    """σ_r(ρ) = sigma_r + sigma_r_per_m·ρ, σ_b, and lag-1 correlations of the residuals."""

    sigma_r: float
    sigma_r_per_m: float
    sigma_b: float
    rho_range: float
    rho_bearing: float
    count: int

    def inflated(self) -> KindNoise:
        fr = float(np.sqrt((1 + self.rho_range) / (1 - self.rho_range)))
        fb = float(np.sqrt((1 + self.rho_bearing) / (1 - self.rho_bearing)))
        return KindNoise(self.sigma_r * fr, self.sigma_r_per_m * fr, self.sigma_b * fb,
                         self.rho_range, self.rho_bearing, self.count)  # fmt: skip

    def R(self, rho: float) -> np.ndarray:
        return np.diag([(self.sigma_r + self.sigma_r_per_m * rho) ** 2, self.sigma_b**2])


def residuals(data: MrclamDataset, kind: str) -> np.ndarray:
    """Rows (observer, target, t, ρ, range residual, bearing residual) of inlier measurements."""
    rows = []
    for n, rd in data.robots.items():
        m = rd.measurements
        is_robot = np.isin(m[:, 1].astype(int), list(data.robots))
        sel = is_robot if kind == "robot" else ~is_robot
        m = m[sel]
        if len(m) == 0:
            continue
        pose, mask = groundtruth_at(rd, m[:, 0])
        target = np.zeros((len(m), 2))
        for k, subject in enumerate(m[:, 1].astype(int)):
            if kind == "robot":
                p, ok = groundtruth_at(data.robots[subject], m[k : k + 1, 0])
                target[k] = p[0, :2] if ok[0] else np.nan
            else:
                target[k] = data.landmarks.get(subject, (np.nan, np.nan))
        d = target - pose[:, :2]
        rho = np.hypot(d[:, 0], d[:, 1])
        e_r = m[:, 2] - rho
        e_b = wrap_array(m[:, 3] - (np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2]))
        ok = mask & np.isfinite(e_r) & (np.abs(e_r) < INLIER_RANGE) & (np.abs(e_b) < INLIER_BEARING)
        rows.append(
            np.column_stack([np.full(ok.sum(), n), m[ok, 1], m[ok, 0], rho[ok], e_r[ok], e_b[ok]])
        )
    return np.concatenate(rows) if rows else np.zeros((0, 6))


def _lag1(res: np.ndarray, col: int, scale: np.ndarray) -> float:
    z = res[:, col] / scale
    order = np.lexsort((res[:, 2], res[:, 1], res[:, 0]))
    r, z = res[order], z[order]
    same = (r[1:, 0] == r[:-1, 0]) & (r[1:, 1] == r[:-1, 1]) & (np.diff(r[:, 2]) < 1.0)
    return float(np.corrcoef(z[:-1][same], z[1:][same])[0, 1])


def calibrate(data: MrclamDataset, kind: str, until: float | None = None) -> KindNoise:
    """R model for `kind` from the residuals of measurements stamped before `until` (or all)."""
    res = residuals(data, kind)
    if until is not None:
        res = res[res[:, 2] < until]
    rho, e_r, e_b = res[:, 3], res[:, 4], res[:, 5]
    centres, rms = [], []
    for lo, hi in itertools.pairwise(BINS):
        s = (rho >= lo) & (rho < hi)
        if s.sum() >= 20:
            centres.append(np.mean(rho[s]))
            rms.append(np.sqrt(np.mean(e_r[s] ** 2)))
    b, a = np.polyfit(centres, rms, 1)
    a, b = max(a, 0.005), max(b, 0.0)
    sigma_b = float(np.sqrt(np.mean(e_b**2)))
    rho_r = _lag1(res, 4, a + b * rho)
    rho_b = _lag1(res, 5, np.full(len(res), sigma_b))
    return KindNoise(float(a), float(b), sigma_b, rho_r, rho_b, len(res))
