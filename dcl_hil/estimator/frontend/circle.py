"""Batched circle and line fits over padded point sets (m candidates × L points, with a mask).

- `fit_known_radius`: Gauss–Newton on Σ(‖p_i − c‖ − R)² over the centre only, started from the
  centroid pushed away from the sensor by R; Cov(c) ≈ σ_r² (JᵀJ)⁻¹ (reference §6.2). This is the
  measurement fit: it beats free fits by 2–5× on short arcs (reference §6.3).
- `fit_taubin`: Taubin's (1991) algebraic fit, Chernov's Newton form; used only to check that a
  free radius is plausible (Kasa is biased small on short arcs).
- `line_rms`: orthogonal (total least squares) line residual, to rule out wall pieces.
- `inscribed_angle_stats`: Xavier et al.'s Inscribed Angle Variance (mean and std of ∠APB).
"""

from __future__ import annotations

import numpy as np


def pad(values: np.ndarray, start: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gather runs values[start:start+length] into an (m, max length) array and its mask."""
    width = int(length.max()) if len(length) else 0
    cols = np.arange(width)
    mask = cols[None, :] < length[:, None]
    idx = np.where(mask, start[:, None] + cols[None, :], 0) % max(len(values), 1)
    return np.where(mask, values[idx], 0.0), mask


def _mean(v: np.ndarray, mask: np.ndarray, n: np.ndarray) -> np.ndarray:
    return np.where(mask, v, 0.0).sum(axis=1) / n


def fit_known_radius(
    x: np.ndarray, y: np.ndarray, mask: np.ndarray, radius: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (m, 2), information JᵀJ (m, 2, 2) and residual RMS (m,) of known-radius fits."""
    n = mask.sum(axis=1)
    cx, cy = _mean(x, mask, n), _mean(y, mask, n)
    norm = np.hypot(cx, cy)
    norm = np.where(norm > 0.0, norm, 1.0)
    cx, cy = cx + radius * cx / norm, cy + radius * cy / norm
    for _ in range(iterations + 1):
        dx, dy = cx[:, None] - x, cy[:, None] - y
        dist = np.hypot(dx, dy)
        dist = np.where(mask & (dist > 1e-12), dist, 1.0)
        jx, jy = np.where(mask, dx / dist, 0.0), np.where(mask, dy / dist, 0.0)
        e = np.where(mask, dist - radius[:, None], 0.0)
        a, b, d = (jx * jx).sum(1), (jx * jy).sum(1), (jy * jy).sum(1)
        gx, gy = (jx * e).sum(1), (jy * e).sum(1)
        det = a * d - b * b
        det = np.where(np.abs(det) > 1e-18, det, 1e-18)
        if _ == iterations:
            break
        cx = cx - (d * gx - b * gy) / det
        cy = cy - (a * gy - b * gx) / det
    info = np.stack([np.stack([a, b], -1), np.stack([b, d], -1)], -2)
    rms = np.sqrt((e * e).sum(1) / n)
    return np.stack([cx, cy], -1), info, rms


def fit_taubin(x: np.ndarray, y: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (m, 2) and radii (m,) of Taubin fits (NaN where the fit is degenerate)."""
    n = mask.sum(axis=1)
    mx, my = _mean(x, mask, n), _mean(y, mask, n)
    xi, yi = np.where(mask, x - mx[:, None], 0.0), np.where(mask, y - my[:, None], 0.0)
    zi = xi * xi + yi * yi
    mxx, myy, mxy = (xi * xi).sum(1) / n, (yi * yi).sum(1) / n, (xi * yi).sum(1) / n
    mxz, myz, mzz = (xi * zi).sum(1) / n, (yi * zi).sum(1) / n, (zi * zi).sum(1) / n
    mz = mxx + myy
    cov_xy = mxx * myy - mxy * mxy
    var_z = mzz - mz * mz
    a3 = 4.0 * mz
    a2 = -3.0 * mz * mz - mzz
    a1 = var_z * mz + 4.0 * cov_xy * mz - mxz * mxz - myz * myz
    a0 = mxz * (mxz * myy - myz * mxy) + myz * (myz * mxx - mxz * mxy) - var_z * cov_xy
    root = np.zeros_like(mz)
    val = a0.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(30):
            slope = a1 + root * (2.0 * a2 + 3.0 * a3 * root)
            new = root - val / slope
            new_val = a0 + new * (a1 + new * (a2 + new * a3))
            ok = np.isfinite(new) & (np.abs(new_val) < np.abs(val))
            if not ok.any():
                break  # every fit has converged (Newton stopped decreasing |P(root)|)
            root, val = np.where(ok, new, root), np.where(ok, new_val, val)
        det = root * root - root * mz + cov_xy
        ux = (mxz * (myy - root) - myz * mxy) / det / 2.0
        uy = (myz * (mxx - root) - mxz * mxy) / det / 2.0
        radius = np.sqrt(ux * ux + uy * uy + mz)
    return np.stack([ux + mx, uy + my], -1), radius


def line_rms(x: np.ndarray, y: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """RMS orthogonal distance to the total-least-squares line: √(smallest scatter eigenvalue)."""
    n = mask.sum(axis=1)
    mx, my = _mean(x, mask, n), _mean(y, mask, n)
    xi, yi = np.where(mask, x - mx[:, None], 0.0), np.where(mask, y - my[:, None], 0.0)
    sxx, syy, sxy = (xi * xi).sum(1) / n, (yi * yi).sum(1) / n, (xi * yi).sum(1) / n
    half_tr = 0.5 * (sxx + syy)
    lam_min = half_tr - np.sqrt(np.maximum(half_tr * half_tr - (sxx * syy - sxy * sxy), 0.0))
    return np.sqrt(np.maximum(lam_min, 0.0))


def inscribed_angle_stats(
    x: np.ndarray, y: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std [rad] of ∠APB over interior points P, A and B the end points (NaN if n < 3)."""
    n = mask.sum(axis=1)
    rows = np.arange(len(n))
    last = np.maximum(n - 1, 0)
    ax, ay = x[:, :1], y[:, :1]
    bx, by = x[rows, last][:, None], y[rows, last][:, None]
    cols = np.arange(x.shape[1])[None, :]
    interior = mask & (cols > 0) & (cols < last[:, None])
    pax, pay, pbx, pby = ax - x, ay - y, bx - x, by - y
    ang = np.arctan2(np.abs(pax * pby - pay * pbx), pax * pbx + pay * pby)
    k = interior.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(interior, ang, 0.0).sum(1) / k
        var = np.where(interior, (ang - mean[:, None]) ** 2, 0.0).sum(1) / k
    return np.where(k > 0, mean, np.nan), np.where(k > 0, np.sqrt(var), np.nan)
