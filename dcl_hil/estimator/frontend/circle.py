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

import math

import numpy as np


def pad(values: np.ndarray, start: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gather runs values[..., start:start+length] (cyclic) into an (..., m, max length) array
    (0 past each run's end) and its (m, max length) mask."""
    width = int(length.max()) if len(length) else 0
    cols = np.arange(width)
    mask = cols[None, :] < length[:, None]
    idx = np.where(mask, start[:, None] + cols[None, :], 0) % max(values.shape[-1], 1)
    return np.where(mask, values[..., idx], 0.0), mask


def _mean(v: np.ndarray, mask: np.ndarray, n: np.ndarray) -> np.ndarray:
    return np.add.reduce(np.where(mask, v, 0.0), axis=1) / n


# A Gauss–Newton step Δc = (JᵀJ)⁻¹Jᵀe from s = [Σjx², Σjxjy, gx, Σjyjx, Σjy², gy] (gx = Σjx·e):
# [Σjy²·gx − Σjxjy·gy, Σjx²·gy − Σjxjy·gx, det] = s[A]·s[C] − s[B]·s[D], with A+B+C+D gathered
# in one take
_GN_TAKE = [4, 0, 0, 1, 1, 1, 2, 5, 4, 5, 2, 1]


def fit_known_radius(
    x: np.ndarray, y: np.ndarray, mask: np.ndarray, radius: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (m, 2), information JᵀJ (m, 2, 2) and residual RMS (m,) of known-radius fits.

    The sums of a step come from one batched matrix product with the padding weighted out, and
    the 2×2 solve from one gather, so a Gauss–Newton step is about fifteen array operations
    whatever m is (they, not the arithmetic, are the cost at a scan's few short runs).
    """
    n = np.count_nonzero(mask, axis=1)
    cx, cy = _mean(x, mask, n), _mean(y, mask, n)
    norm = np.hypot(cx, cy)
    norm = np.where(norm > 0.0, norm, 1.0)
    c = np.empty((len(n), 2))
    c[:, 0], c[:, 1] = cx + radius * cx / norm, cy + radius * cy / norm
    m, width = x.shape
    p = np.empty((m, 2, width))
    p[:, 0], p[:, 1] = x, y
    w = mask.astype(float)
    w2 = w[:, None]
    r = radius[:, None]
    b = np.empty((m, 3, width))  # jx, jy, e of every row (padding: finite, weighted out)
    j, e = b[:, :2], b[:, 2]
    bt = b.transpose(0, 2, 1)
    for it in range(iterations + 1):
        d = c[:, :, None] - p
        dist = np.hypot(d[:, 0], d[:, 1])
        if not np.minimum.reduce(dist, axis=None) > 1e-12:  # a point on the centre
            dist = np.where(mask & (dist > 1e-12), dist, 1.0)
        np.divide(d, dist[:, None], out=j)
        np.subtract(dist, r, out=e)
        s = np.matmul(j * w2, bt).reshape(m, 6)  # Σjx², Σjxjy, Σjx·e, Σjyjx, Σjy², Σjy·e
        t = s.take(_GN_TAKE, axis=1)
        q = t[:, :3] * t[:, 6:9] - t[:, 3:6] * t[:, 9:]  # Δc numerators, det
        det = q[:, 2]
        if not np.minimum.reduce(det) > 1e-18:
            det = np.where(np.abs(det) > 1e-18, det, 1e-18)
        if it == iterations:
            break
        c = c - q[:, :2] / det[:, None]
    e *= w
    rms = np.sqrt(np.add.reduce(e * e, axis=1) / n)
    return c, s.take([0, 1, 3, 4], axis=1).reshape(m, 2, 2), rms


def centred_moments(x: np.ndarray, y: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, ...]:
    """(n, mean x, mean y, x − mean, y − mean (0 in the padding), Mxx, Myy, Mxy) per row: what
    the Taubin fit and the line fit share."""
    n = np.count_nonzero(mask, axis=1)
    mx, my = _mean(x, mask, n), _mean(y, mask, n)
    xi, yi = np.where(mask, x - mx[:, None], 0.0), np.where(mask, y - my[:, None], 0.0)
    mxx, myy, mxy = np.add.reduce(np.array([xi * xi, yi * yi, xi * yi]), axis=2) / n
    return n, mx, my, xi, yi, mxx, myy, mxy


def _newton_roots(a0: np.ndarray, a1: np.ndarray, a2: np.ndarray, a3: np.ndarray) -> np.ndarray:
    """Newton on a0 + a1·r + a2·r² + a3·r³ from r = 0, per row, while |P(r)| keeps decreasing
    (at most 30 steps). Python floats: a row takes a few steps, and the IEEE arithmetic is the
    same as numpy's element-wise."""
    out = []
    for c0, c1, c2, c3 in zip(a0.tolist(), a1.tolist(), a2.tolist(), a3.tolist(), strict=True):
        root, val = 0.0, c0
        for _ in range(30):
            slope = c1 + root * (2.0 * c2 + 3.0 * c3 * root)
            if slope == 0.0 or slope != slope:
                break  # the step would be ±inf or NaN
            new = root - val / slope
            new_val = c0 + new * (c1 + new * (c2 + new * c3))
            if not (math.isfinite(new) and abs(new_val) < abs(val)):
                break
            root, val = new, new_val
        out.append(root)
    return np.array(out, dtype=float)


def taubin_from_moments(
    moments: tuple[np.ndarray, ...],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre x, centre y and radius (each (m,)) of `fit_taubin`, from `centred_moments`."""
    n, mx, my, xi, yi, mxx, myy, mxy = moments
    zi = xi * xi + yi * yi
    mxz, myz, mzz = np.add.reduce(np.array([xi, yi, zi]) * zi, axis=2) / n
    mz = mxx + myy
    cov_xy = mxx * myy - mxy * mxy
    var_z = mzz - mz * mz
    a3 = 4.0 * mz
    a2 = -3.0 * mz * mz - mzz
    a1 = var_z * mz + 4.0 * cov_xy * mz - mxz * mxz - myz * myz
    a0 = mxz * (mxz * myy - myz * mxy) + myz * (myz * mxx - mxz * mxy) - var_z * cov_xy
    root = _newton_roots(a0, a1, a2, a3)
    with np.errstate(divide="ignore", invalid="ignore"):
        det = root * root - root * mz + cov_xy
        ux = (mxz * (myy - root) - myz * mxy) / det / 2.0
        uy = (myz * (mxx - root) - mxz * mxy) / det / 2.0
        radius = np.sqrt(ux * ux + uy * uy + mz)
    return ux + mx, uy + my, radius


def fit_taubin(x: np.ndarray, y: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (m, 2) and radii (m,) of Taubin fits (NaN where the fit is degenerate)."""
    cx, cy, radius = taubin_from_moments(centred_moments(x, y, mask))
    return np.stack([cx, cy], -1), radius


def line_rms_from_moments(moments: tuple[np.ndarray, ...]) -> np.ndarray:
    """`line_rms` from `centred_moments`."""
    _, _, _, _, _, sxx, syy, sxy = moments
    half_tr = 0.5 * (sxx + syy)
    lam_min = half_tr - np.sqrt(np.maximum(half_tr * half_tr - (sxx * syy - sxy * sxy), 0.0))
    return np.sqrt(np.maximum(lam_min, 0.0))


def line_rms(x: np.ndarray, y: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """RMS orthogonal distance to the total-least-squares line: √(smallest scatter eigenvalue)."""
    return line_rms_from_moments(centred_moments(x, y, mask))


def inscribed_angle_stats(
    x: np.ndarray, y: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std [rad] of ∠APB over interior points P, A and B the end points (NaN if n < 3)."""
    n = np.count_nonzero(mask, axis=1)
    rows = np.arange(len(n))
    last = np.maximum(n - 1, 0)
    ax, ay = x[:, :1], y[:, :1]
    bx, by = x[rows, last][:, None], y[rows, last][:, None]
    cols = np.arange(x.shape[1])[None, :]
    interior = mask & (cols > 0) & (cols < last[:, None])
    pax, pay, pbx, pby = ax - x, ay - y, bx - x, by - y
    ang = np.arctan2(np.abs(pax * pby - pay * pbx), pax * pbx + pay * pby)
    k = np.count_nonzero(interior, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.add.reduce(np.where(interior, ang, 0.0), axis=1) / k
        var = np.add.reduce(np.where(interior, (ang - mean[:, None]) ** 2, 0.0), axis=1) / k
    return np.where(k > 0, mean, np.nan), np.where(k > 0, np.sqrt(var), np.nan)
