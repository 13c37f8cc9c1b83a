"""Noise calibration of a MRCLAM dataset against its ground truth (estimation.md §6.4, §9.3):
range–bearing residuals of every measurement per kind (landmark, robot), and the commanded
velocities against the ground-truth motion. Nothing here looks at any filter's output.

Measurement model per kind (every choice is argued in docs/estimator.md, "Noise model"):
- outliers: a coarse window (|Δr| < 1 m, |Δb| < 0.3 rad, §9.3) and then a χ²₂(0.999) gate on the
  residual normalized by the robust model, refitted until the inlier set is stable;
- camera: per observer, the bearing error β₀ + k·β on the measured bearing β (mount yaw and
  focal-length scale of that robot's camera), fitted on both kinds and removed first;
- bias: range b₀ + ρ·(b₁ + c₂·β²) by least squares (a range from apparent size: a scale error
  that grows towards the image edges, and the barcode sitting ahead of the tracked centre),
  bearing by the median; all are subtracted from the measurements;
- scale: σ_r(ρ) = a + c·ρ and σ_b(ρ)² = σ_b₀² + (d/ρ)² fitted to the per-range-bin MAD scale
  (d: a lateral offset of the barcode centre, which matters most up close);
- correlation: range–bearing from the normalized residuals (it goes into R's off-diagonal), and
  the lag-1 correlation ρ₁ of successive residuals of one (observer, target) pair;
- timing: the commands' delay (they act ≈0.2 s after their stamp) and the camera's latency (an
  image is ≈30 ms older than its stamp), fitted first; the rest is fitted on the retimed data;
- inflation: the errors of one pair are strongly correlated in time (≈0.96 between successive
  range residuals on dataset 6: a barcode seen from a similar place is mis-ranged the same way),
  so a filter that treats them as independent is overconfident. The variance is multiplied by
  the measured ratio of the variance of a pair's summed residuals within the filter's memory
  (`memory_s`) to that of as many independent ones (`window_inflation`);
- odometry: input densities growing with |V| and |ω|, fitted on spans of the same memory (the
  commands' errors are correlated in time too: a white density measured over a shorter span
  than the filter relies on the commands is too small).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.optimize import nnls

from dcl_hil.datasets.mrclam import MrclamDataset, RobotData, groundtruth_at, retimed
from dcl_hil.estimator.models import wrap_array
from dcl_hil.eval.noise_model import KINDS, CameraNoise, KindNoise, NoiseModel, OdometryNoise

INLIER_RANGE = 1.0  # m, as in estimation.md §9.3
INLIER_BEARING = 0.3  # rad
GATE = 13.8155  # χ²₂(0.999) on the normalized residual
BINS = (0.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 9.0)  # m
MIN_BIN = 20  # residuals for a bin's scale to count
MAD_TO_SIGMA = 1.4826
LAG_EDGES = (0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0, 16.0, 24.0)  # s
MIN_CAMERA = 100  # residuals of an observer for its camera terms to be fitted


@dataclass(frozen=True)
class FitOptions:
    """How a model is fitted (recorded in its provenance)."""

    memory_s: float = 10.0  # filter memory: correlated residuals and command errors over it
    pair_gap_s: float = 1.0  # successive residuals of a pair closer than this are "successive"
    odometry: bool = True  # fit the input noise densities from ground truth too


def residuals(data: MrclamDataset, kind: str) -> np.ndarray:
    """Rows (observer, target, t, ρ, range residual, bearing residual, measured bearing) of the
    measurements of `kind` inside the coarse window, with ground truth at both ends. ρ is the
    true range: a fit against the measured one, which contains the error, would bias the
    range-dependent slopes. The measured bearing is where the target was in the image."""
    rows = []
    for n, rd in data.robots.items():
        m = rd.measurements
        is_robot = np.isin(m[:, 1].astype(int), list(data.robots))
        m = m[is_robot if kind == "robot" else ~is_robot]
        if len(m) == 0:
            continue
        pose, mask = groundtruth_at(rd, m[:, 0])
        target = np.full((len(m), 2), np.nan)
        subjects = m[:, 1].astype(int)
        if kind == "robot":
            for s in np.unique(subjects):
                k = subjects == s
                p, ok = groundtruth_at(data.robots[s], m[k, 0])
                target[k] = np.where(ok[:, None], p[:, :2], np.nan)
        else:
            for s in np.unique(subjects):
                target[subjects == s] = data.landmarks.get(s, (np.nan, np.nan))
        d = target - pose[:, :2]
        rho = np.hypot(d[:, 0], d[:, 1])
        e_r = m[:, 2] - rho
        e_b = wrap_array(m[:, 3] - (np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2]))
        with np.errstate(invalid="ignore"):
            ok = mask & (np.abs(e_r) < INLIER_RANGE) & (np.abs(e_b) < INLIER_BEARING)
        rows.append(np.column_stack([np.full(ok.sum(), n), m[ok, 1], m[ok, 0], rho[ok],
                                     e_r[ok], e_b[ok], m[ok, 3]]))  # fmt: skip
    return np.concatenate(rows) if rows else np.zeros((0, 7))


def _mad(x: np.ndarray) -> float:
    return MAD_TO_SIGMA * float(np.median(np.abs(x - np.median(x))))


def _binned_scale(rho: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bin centre, RMS, count) of the range bins holding at least MIN_BIN residuals."""
    out = []
    for lo, hi in itertools.pairwise(BINS):
        s = (rho >= lo) & (rho < hi)
        if s.sum() >= MIN_BIN:
            out.append((float(np.mean(rho[s])), float(np.sqrt(np.mean(e[s] ** 2))), int(s.sum())))
    if len(out) < 2:
        raise ValueError(f"too few residuals to fit a range-dependent scale ({len(rho)})")
    return tuple(np.array(c) for c in zip(*out, strict=True))


def _fit_once(res: np.ndarray) -> dict:
    """Bias and RMS scale of the rows `res` (the current inliers)."""
    rho, e_r, e_b, beta = res[:, 3], res[:, 4], res[:, 5], res[:, 6]
    design = np.column_stack([np.ones(len(rho)), rho, rho * beta**2])
    (b0, b1, c2), *_ = np.linalg.lstsq(design, e_r)
    bearing_bias = float(np.median(e_b))
    centre, s_r, count = _binned_scale(rho, e_r - design @ (b0, b1, c2))
    w = np.sqrt(count)
    (a, c), _ = nnls(np.column_stack([w, w * centre]), w * s_r)
    a = max(a, 0.005)  # no σ below 5 mm at zero range: the camera is not that good anywhere
    centre, s_b, count = _binned_scale(rho, e_b - bearing_bias)
    w = np.sqrt(count)
    (v0, d2), _ = nnls(np.column_stack([w, w / centre**2]), w * s_b**2)
    return {"range_bias": float(b0), "range_bias_per_m": float(b1),
            "range_bias_per_m_rad2": float(c2), "bearing_bias": bearing_bias,
            "sigma_r": float(a), "sigma_r_per_m": float(c),
            "sigma_b": max(math.sqrt(v0), 1e-4), "sigma_b_offset_m": math.sqrt(d2)}  # fmt: skip


def _normalized(res: np.ndarray, p: dict) -> tuple[np.ndarray, np.ndarray]:
    rho, beta = res[:, 3], res[:, 6]
    scale = p["range_bias_per_m"] + p["range_bias_per_m_rad2"] * beta**2
    z_r = (res[:, 4] - p["range_bias"] - scale * rho) / (p["sigma_r"] + p["sigma_r_per_m"] * rho)
    s_b = np.hypot(p["sigma_b"], p["sigma_b_offset_m"] / np.maximum(rho, 0.1))
    return z_r, (res[:, 5] - p["bearing_bias"]) / s_b


def _successive(res: np.ndarray, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """(order, mask of rows whose predecessor is the same pair within `gap`)."""
    order = np.lexsort((res[:, 2], res[:, 1], res[:, 0]))
    r = res[order]
    dt = np.diff(r[:, 2])
    same = (r[1:, 0] == r[:-1, 0]) & (r[1:, 1] == r[:-1, 1]) & (dt < gap)
    return order, same


def window_inflation(res: np.ndarray, z: np.ndarray, memory: float) -> float:
    """How much the variance of a sum of one pair's normalized residuals `z` over `memory` s
    exceeds that of as many independent ones: Σ_w (Σ_{i∈w} z_i)² / Σ_w n_w, over windows w of
    `memory` s per (observer, target) pair, relative to mean(z²). Measured, not modelled: the
    correlation of these errors is not AR(1) (dataset 6's bearing residuals keep ≈0.45 at 4 s
    where an AR(1) of their lag-1 value 0.55 is at 0.0001), and the windows hold the
    measurements a pair really has, not a continuous stream."""
    key = res[:, 0] * 1000 + res[:, 1]
    window = np.floor((res[:, 2] - res[:, 2].min()) / memory)
    _, cell = np.unique(np.column_stack([key, window]), axis=0, return_inverse=True)
    sums = np.bincount(cell.ravel(), weights=z)
    return max(float(np.sum(sums**2) / len(z) / np.mean(z**2)), 1.0)


def correlation_function(res: np.ndarray, zs: list[np.ndarray], memory: float) -> tuple:
    """(lags, [correlation per z in `zs`]) of one pair's normalized residuals against the time
    between them: mean(z_i·z_j)/mean(z²) over the pairs of measurements of one (observer,
    target) pair in each LAG_EDGES bin below `memory`, at the bin's mean lag (bins with fewer
    than MIN_BIN products are left out)."""
    order = np.lexsort((res[:, 2], res[:, 1], res[:, 0]))
    key, t = res[order, 0] * 1000 + res[order, 1], res[order, 2]
    zs = [z[order] for z in zs]
    edges = np.array([e for e in LAG_EDGES if e < memory] + [memory])
    lags, counts = np.zeros(len(edges) - 1), np.zeros(len(edges) - 1)
    sums = [np.zeros(len(edges) - 1) for _ in zs]
    for k in range(1, len(t)):  # sorted by pair and time: the k-th neighbour is ever further
        d = t[k:] - t[:-k]
        near = (key[k:] == key[:-k]) & (d < memory)
        if not near.any():
            break
        b = np.searchsorted(edges, d[near], side="right") - 1
        lags += np.bincount(b, d[near], len(lags))
        counts += np.bincount(b, None, len(lags))
        for total, z in zip(sums, zs, strict=True):
            total += np.bincount(b, (z[k:] * z[:-k])[near], len(lags))
    ok = counts >= MIN_BIN
    corr = [
        np.clip(total[ok] / counts[ok] / np.mean(z**2), -0.99, 0.99)
        for total, z in zip(sums, zs, strict=True)
    ]
    return tuple(map(float, lags[ok] / counts[ok])), [tuple(map(float, c)) for c in corr]


def fit_kind(res: np.ndarray, options: FitOptions) -> KindNoise:
    """The KindNoise of residual rows `res` (module doc)."""
    # Start from the MAD (robust to the outliers), then refit the RMS on the gated inliers until
    # the set is stable: σ is the RMS of what the gate keeps, i.e. of what a filter would fuse.
    e_r, e_b = res[:, 4], res[:, 5]
    keep = (np.abs(e_r - np.median(e_r)) < 3 * _mad(e_r)) & (np.abs(e_b) < 3 * _mad(e_b) + 0.01)
    for _ in range(20):
        p = _fit_once(res[keep])
        z_r, z_b = _normalized(res, p)
        new = z_r**2 + z_b**2 <= GATE
        if np.array_equal(new, keep):
            break
        keep = new
    z_r, z_b = z_r[keep], z_b[keep]
    inl = res[keep]
    order, same = _successive(inl, options.pair_gap_s)
    zr, zb = z_r[order], z_b[order]
    rho_r = float(np.corrcoef(zr[:-1][same], zr[1:][same])[0, 1])
    rho_b = float(np.corrcoef(zb[:-1][same], zb[1:][same])[0, 1])
    lags, (corr_r, corr_b) = correlation_function(inl, [z_r, z_b], options.memory_s)
    return KindNoise(
        **p,
        corr_rb=float(np.corrcoef(z_r, z_b)[0, 1]),
        rho_range=rho_r,
        rho_bearing=rho_b,
        inflation_range=window_inflation(inl, z_r, options.memory_s),
        inflation_bearing=window_inflation(inl, z_b, options.memory_s),
        count=int(keep.sum()),
        outliers=int((~keep).sum()),
        corr_lags_s=lags,
        corr_range=corr_r,
        corr_bearing=corr_b,
        memory_s=options.memory_s,
    )


def _integrated_commands(data: MrclamDataset, t0: float, t1: float) -> list:
    """Per robot (fine grid, ∫V, ∫ω, ∫|V|, ∫|ω|) of the commands as the filters see them (held,
    zeroed when stale), from 0.5 s before t0 so that a lag of up to 0.5 s can be evaluated."""
    from dcl_hil.datasets.mrclam import commands

    step = 0.005
    out = []
    for rd in data.robots.values():
        cmds = np.array(commands(rd.odometry, t0 - 0.5, t1, stale_after=1.5))
        fine = np.arange(t0 - 0.5, t1 + step, step)
        k = np.searchsorted(cmds[:, 0], fine[:-1], side="right") - 1
        v, w = cmds[k, 1] * step, cmds[k, 2] * step
        out.append((fine, *(np.concatenate([[0.0], np.cumsum(c)]) for c in (v, w, abs(v), abs(w)))))
    return out


def _command_errors(data: MrclamDataset, t0: float, t1: float, horizon: float, lag: float = 0.0,
                    integrals: list | None = None) -> np.ndarray:  # fmt: skip
    """Rows (forward error, heading error, distance, angle) per span of `horizon` s: the
    ground-truth forward displacement (along the mean heading) and heading change against the
    commands integrated over the span, `lag` s earlier, with the commanded distance ∫|V| and
    angle ∫|ω| over the span."""
    integrals = integrals or _integrated_commands(data, t0, t1)
    rows = []
    for rd, (fine, *cumulative) in zip(data.robots.values(), integrals, strict=True):
        start = np.arange(t0, t1 - horizon, horizon)
        a, ok_a = groundtruth_at(rd, start)
        b, ok_b = groundtruth_at(rd, start + horizon)
        V, W, S, A = (np.interp(start + horizon - lag, fine, c) - np.interp(start - lag, fine, c)
                      for c in cumulative)  # fmt: skip
        dth = wrap_array(b[:, 2] - a[:, 2])
        mid = a[:, 2] + dth / 2
        fwd = (b[:, 0] - a[:, 0]) * np.cos(mid) + (b[:, 1] - a[:, 1]) * np.sin(mid)
        rows.append(np.column_stack([fwd - V, dth - W, S, A])[ok_a & ok_b])
    return np.concatenate(rows)


def fit_command_lag(data: MrclamDataset, t0: float, t1: float) -> float:
    """The delay [s] between a command's stamp and the motion it causes (drive and controller
    lag): the shift in [0, 0.5] s, to 10 ms, that minimizes the heading error of the integrated
    commands over 1 s spans (dataset 6: ≈0.2 s, which halves the heading error variance)."""
    integrals = _integrated_commands(data, t0, t1)
    lags = np.arange(0.0, 0.505, 0.01)
    cost = [np.sum(_command_errors(data, t0, t1, 1.0, lag, integrals)[:, 1] ** 2) for lag in lags]
    return float(lags[int(np.argmin(cost))])


def _robust_lstsq(design: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least-squares coefficients of y on `design`, refitted on the rows within 3 MAD of the fit
    (trimming on y itself would flatten the slopes)."""
    keep = np.ones(len(y), dtype=bool)
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(design[keep], y[keep])
        e = y - design @ coef
        keep = np.abs(e - np.median(e)) < 3 * _mad(e)
    return coef


def fit_camera(data: MrclamDataset, t0: float, t1: float) -> tuple[float, dict[int, CameraNoise]]:
    """(latency [s], per-observer CameraNoise) from the bearing residuals of both kinds in
    [t0, t1), fitted jointly: e_b = β₀ₙ + kₙ·β + δ·ω, with β the measured bearing and ω the
    observer's true turn rate. A late stamp shows as a bearing error ω·δ (δ: how long before its
    stamp the image was taken); a yaw of the camera's mount is β₀, a focal-length error k
    (dataset 6, robot 4: −20 mrad and +3.5 %). Jointly, because where a turning robot sees its
    targets in the image correlates with its turn rate: fitted alone, either absorbs the other.
    One latency for all cameras (same model and software); observers with fewer than
    MIN_CAMERA rows get no camera terms."""
    res = np.concatenate([residuals(data, kind) for kind in KINDS])
    res = res[(res[:, 2] >= t0) & (res[:, 2] < t1)]
    omega = np.empty(len(res))
    observers = []
    columns = []
    for n in map(int, np.unique(res[:, 0])):
        s = res[:, 0] == n
        before, _ = groundtruth_at(data.robots[n], res[s, 2] - 0.05)
        after, _ = groundtruth_at(data.robots[n], res[s, 2] + 0.05)
        omega[s] = (after[:, 2] - before[:, 2]) / 0.1
        if s.sum() >= MIN_CAMERA:
            observers.append(n)
            columns += [s.astype(float), s * res[:, 6]]
    # the observers' offsets replace the common intercept
    intercepts = columns or [np.ones(len(res))]
    coef = _robust_lstsq(np.column_stack([omega, *intercepts]), res[:, 5])
    latency, per = float(coef[0]), coef[1:]
    cameras = {n: CameraNoise(float(per[2 * i]), float(per[2 * i + 1]))
               for i, n in enumerate(observers)}  # fmt: skip
    return latency, cameras


def calibrated(data: MrclamDataset, model: NoiseModel) -> MrclamDataset:
    """A copy of `data` whose measurements have the model's camera and kind biases removed
    (`NoiseModel.correct`), as the filters are to see them."""
    robots = {}
    for n, rd in data.robots.items():
        m = rd.measurements.copy()
        is_robot = np.isin(m[:, 1].astype(int), list(data.robots))
        m[:, 2], m[:, 3] = model.correct(n, is_robot, m[:, 2], m[:, 3])
        robots[n] = RobotData(rd.odometry, m, rd.groundtruth)
    return replace(data, robots=robots)


def fit_odometry(data: MrclamDataset, t0: float, t1: float, horizon: float, lag: float = 0.0
) -> OdometryNoise:  # fmt: skip
    """Input noise densities of the commands (`lag`: their fitted delay, recorded) over spans of
    `horizon` s. Slip and command tracking errors grow with the motion, so each squared error is
    fitted (non-negative least squares) as q·T + a·(distance commanded) + b·(angle commanded),
    the terms of ProcessNoise's q(V, ω) = q + a·|V| + b·|ω| integrated over the span. Ordinary
    least squares on the squared errors, not a robust fit: the large errors while turning are
    exactly what Q must cover, not outliers. The heading random walk is left at 0.
    """
    e_v, e_w, dist, angle = _command_errors(data, t0, t1, horizon).T
    design = np.column_stack([np.full(len(dist), horizon), dist, angle])
    (q_v, v_per_v, v_per_w), _ = nnls(design, e_v**2)
    (q_w, w_per_v, w_per_w), _ = nnls(design, e_w**2)
    return OdometryNoise(
        math.sqrt(q_v), math.sqrt(q_w), 0.0, horizon, lag,
        float(v_per_v), float(v_per_w), float(w_per_v), float(w_per_w),
    )  # fmt: skip


def fit(data: MrclamDataset, t0: float, t1: float, options: FitOptions | None = None) -> NoiseModel:
    """The noise model of `data` fitted on the span [t0, t1) (provenance recorded)."""
    options = options or FitOptions()
    latency, cameras = fit_camera(data, t0, t1)
    lag = fit_command_lag(data, t0, t1) if options.odometry else 0.0
    data = retimed(data, lag, latency)  # the residuals below are those the filters will see
    inside = {}
    for kind in KINDS:
        res = residuals(data, kind)
        inside[kind] = res[(res[:, 2] >= t0) & (res[:, 2] < t1)]
    for res in inside.values():  # the kinds are fitted on camera-corrected bearings
        for n, camera in cameras.items():
            s = res[:, 0] == n
            res[s, 5] -= camera.bias(res[s, 6])
            res[s, 6] -= camera.bias(res[s, 6])
    kinds = {kind: fit_kind(res, options) for kind, res in inside.items()}
    odometry = None
    if options.odometry:
        odometry = fit_odometry(data, t0, t1, options.memory_s, lag)
    provenance = {
        "dataset": data.path.name,
        "path": str(data.path),
        "robots": sorted(data.robots),
        "t0": float(t0),
        "t1": float(t1),
        "span_s": float(t1 - t0),
        "options": asdict(options),
        "tool": "dcl_hil.eval.mrclam_calibration.fit",
    }
    return NoiseModel(kinds, odometry, provenance, latency, cameras)
