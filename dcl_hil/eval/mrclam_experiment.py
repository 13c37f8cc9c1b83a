"""Run the estimators on a UTIAS MRCLAM sub-dataset and report the metrics JSON.

Protocol (the untuned reference protocol of estimation.md §9.6, so the numbers are comparable):
Euler unicycle; commands held, zeroed after 1.5 s; input noise densities σ_v = 0.05 m/s/√Hz,
σ_ω = 0.10 rad/s/√Hz plus a heading random walk of 0.002 rad/√s; σ_r = 0.15 m, σ_b = 0.05 rad for
both measurement kinds; gate χ²₂(0.99) = 9.21; initial pose from ground truth with P0 = 0.05²·I;
the common ground-truth span (772 s on dataset 6); measurements applied at their own stamps (not
rounded to a grid); evaluation on a uniform grid of `eval_dt` (0.1 s) with ground-truth dropouts
longer than 0.5 s masked. `regime="blind"`: only robots 1 and 2 use landmarks.

`noise="calibrated"` (reported separately, it is tuned on the same data): the noise model of
`mrclam_calibration`, fitted against ground truth — the commands' lag and the camera's latency
(applied to the stamps), per camera and per kind biases (removed from the measurements), R(ρ)
and each measurement's inflation for its correlation with the same pair's measurements within
the filter's memory, and input noise densities growing with |V| and |ω|.
`noise="holdout"` is the honest version: the model is fitted on the first half of the span only,
and the metrics score only the second half (the filters still run over the whole span).

Method names follow the paper: CCL/DCL fuse robot–robot measurements only, the -LM variants
add the static landmarks; NAIVE uses both. In MRCLAM every robot carries the camera, so every
robot observes.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from dcl_hil.datasets import mrclam
from dcl_hil.errors import ConfigError
from dcl_hil.estimator import METHODS, create
from dcl_hil.estimator.chi2 import chi2_ppf
from dcl_hil.estimator.events import (
    CHI2_2_99,
    FilterConfig,
    LandmarkObservation,
    RobotObservation,
)
from dcl_hil.estimator.messages import StateBroadcast
from dcl_hil.estimator.models import ProcessNoise
from dcl_hil.eval.metrics import anees_bounds, bandwidth_reduction, method_metrics, nis_summary
from dcl_hil.eval.mrclam_calibration import FitOptions, calibrated, fit
from dcl_hil.eval.noise_model import NoiseModel
from dcl_hil.eval.replay import Replay, replay
from dcl_hil.eval.trajectory import Trajectory

REGIMES = {"full": None, "blind": frozenset({1, 2})}
NOISE_MODELS = ("reference", "calibrated", "holdout")
SCORES = ("all", "second-half")


@dataclass(frozen=True)
class MrclamProtocol:
    sigma_v: float = 0.05
    sigma_w: float = 0.10
    sigma_theta_rw: float = 0.002
    sigma_r: float = 0.15
    sigma_r_per_m: float = 0.0  # range std grows by this per metre of range (0: constant)
    sigma_b: float = 0.05
    gate: float | None = CHI2_2_99
    p0_std: float = 0.05
    midpoint: bool = False
    eval_dt: float = 0.1
    stale_after: float = 1.5
    broadcast_hz: float = 6.0  # baseline continuous broadcast rate for the bandwidth figure


def run_mrclam(
    directory,
    regime: str = "full",
    methods: Sequence[str] | None = None,
    protocol: MrclamProtocol | None = None,
    window: tuple[float, float] | None = None,
    data: mrclam.MrclamDataset | None = None,
    noise: str | NoiseModel = "reference",
    plot_dir=None,
    fit_options: FitOptions | None = None,
    progress=None,
    score: str = "all",
) -> dict:
    """Metrics JSON for `methods` (default: all) on one sub-dataset.

    `window` = (start, end) seconds relative to the common span start (None: the whole span).
    `noise`: one of NOISE_MODELS, or a saved NoiseModel (its R, biases and, if it has them, its
    input noise densities replace the protocol's). `fit_options`: how "calibrated"/"holdout" fit.
    `plot_dir`: if given, write trajectory, error and NEES plots there (eval.mrclam_plots).
    `progress(method, done, total)`: called as each method consumes its events.
    `score`: "all", or "second-half" (what "holdout" does: so that a model fitted on the first
    half and saved gives the holdout figures again through `noise=<the loaded model>`).
    """
    if not isinstance(noise, NoiseModel) and noise not in NOISE_MODELS:
        raise ConfigError("noise", f"{noise!r}; choose from {list(NOISE_MODELS)}")
    if score not in SCORES:
        raise ConfigError("score", f"{score!r}; choose from {list(SCORES)}")
    if regime not in REGIMES:
        raise ConfigError("regime", f"{regime!r}; choose from {sorted(REGIMES)}")
    methods = list(methods or METHODS)
    for name in methods:
        if name.upper() not in METHODS:
            raise ConfigError("methods", f"unknown method {name!r}; choose from {list(METHODS)}")
    proto = protocol or MrclamProtocol()
    data = data or mrclam.load(directory)
    t0, t1 = data.common_span
    if window is not None:
        t0, t1 = t0 + window[0], min(t1, t0 + window[1])
    split = t0 + 0.5 * (t1 - t0) if noise == "holdout" or score == "second-half" else None
    label = noise if isinstance(noise, str) else "model"
    if noise in ("calibrated", "holdout"):
        noise = fit(data, t0, split if noise == "holdout" else t1, fit_options)
    model = noise if isinstance(noise, NoiseModel) else None
    if model is not None:  # the stamps the model was fitted with, its biases removed
        data = calibrated(mrclam.retimed(data, model.command_lag_s, model.camera_latency_s), model)
    events = _events(data, t0, t1, proto, model)
    noise = ProcessNoise(proto.sigma_v**2, proto.sigma_w**2, proto.sigma_theta_rw**2)
    if model is not None and model.odometry is not None:
        noise = model.odometry.process_noise()
    config = FilterConfig(
        noise=noise,
        midpoint=proto.midpoint,
        gate=proto.gate,
        input_mode="hold",
        landmarks=data.landmarks,
        landmark_robots=REGIMES[regime],
    )
    grid = np.arange(t0, t1, proto.eval_dt)
    truth = {n: mrclam.groundtruth_at(rd, grid) for n, rd in data.robots.items()}
    scored = truth
    if split is not None:  # score only the half the calibration never saw
        scored = {n: (pose, mask & (grid >= split)) for n, (pose, mask) in truth.items()}
    initial = {n: (truth[n][0][0].copy(), proto.p0_std**2 * np.eye(3)) for n in data.robots}
    initial = {
        n: (np.array([x[0], x[1], np.angle(np.exp(1j * x[2]))]), P) for n, (x, P) in initial.items()
    }
    report: dict = {"methods": {}, "nis": {}, "counts": {}, "comm": {}, "cpu_s": {}}
    tracks: dict = {}
    duration = t1 - t0
    for name in methods:
        started = time.process_time()
        method = create(name.upper(), initial, t0, config)
        estimates = _replay(method, events, grid, progress)
        key = method.name
        report["cpu_s"][key] = time.process_time() - started
        report["methods"][key] = method_metrics(estimates, scored)
        report["nis"][key] = {k: nis_summary(v) for k, v in method.accounting.nis.items()}
        report["counts"][key] = method.accounting.as_dict()
        comm = _comm(method, len(data.robots), duration, proto)
        if comm:
            report["comm"][key] = comm
        if plot_dir is not None:
            tracks[key] = {r: Trajectory(grid, xs, Ps) for r, (xs, Ps) in estimates.items()}
    if plot_dir is not None:
        _plot(pathlib.Path(plot_dir), data, t0, t1, tracks, split)
    report["dataset"] = _dataset_report(data, regime, proto, t0, duration, len(events), split)
    report["dataset"]["noise"] = label
    report["dataset"]["noise_model"] = None if model is None else model.as_dict()
    return report


def _replay(method, events: list, grid: np.ndarray, progress) -> dict:
    """`replay`, in chunks of events so that `progress(method, done, total)` can follow it."""
    if progress is None:
        return replay(method, events, grid)
    run = Replay(method)
    run.add_times(grid)
    chunk = max(len(events) // 100, 1)
    for k in range(0, len(events), chunk):
        run.feed(events[k : k + chunk])
        progress(method.name, min(k + chunk, len(events)), len(events))
    return run.finish()


def _events(data: mrclam.MrclamDataset, t0: float, t1: float, proto: MrclamProtocol, model):
    """Estimator events with the protocol's R, or with the model's R(ρ) (its biases are already
    removed from `data`: `calibrated`)."""
    if model is None:

        def R(rho: float) -> np.ndarray:
            return np.diag([(proto.sigma_r + proto.sigma_r_per_m * rho) ** 2, proto.sigma_b**2])

        return mrclam.events(data, t0, t1, R, R, proto.stale_after)
    lm, rb = model.kinds["landmark"], model.kinds["robot"]
    events = mrclam.events(data, t0, t1, lm.R, rb.R, proto.stale_after)
    return _inflated_per_measurement(events, model)


def _inflated_per_measurement(events: list, model: NoiseModel) -> list:
    """`events` with each measurement's R inflated by its own factors (KindNoise.
    neighbour_inflation over the stamps of its observer–target pair) instead of the kind's
    constant ones, for the kinds whose model has a correlation function (schema /2)."""
    pairs: dict = {}
    for i, ev in enumerate(events):
        if isinstance(ev, LandmarkObservation):
            pairs.setdefault(("landmark", ev.robot, ev.landmark), []).append(i)
        elif isinstance(ev, RobotObservation):
            pairs.setdefault(("robot", ev.observer, ev.observed), []).append(i)
    events = list(events)
    for (kind, _, _), index in pairs.items():
        noise = model.kinds[kind]
        if not noise.corr_lags_s:
            continue
        k_r, k_b = noise.neighbour_inflation(np.array([events[i].t for i in index]))
        for i, a, b in zip(index, k_r, k_b, strict=True):
            ev = events[i]
            events[i] = replace(ev, R=noise.R(ev.range, (a, b)))
    return events


def _dataset_report(
    data: mrclam.MrclamDataset,
    regime: str,
    proto: MrclamProtocol,
    t0: float,
    duration: float,
    n_events: int,
    split,
) -> dict:
    """What was run on what: the dataset, span, protocol, noise model and bounds."""
    return {
        "path": str(data.path),
        "regime": regime,
        "span_s": duration,
        "t0": t0,
        "eval_dt": proto.eval_dt,
        "events": n_events,
        "loader_counts": data.counts,
        "protocol": proto.__dict__,
        "scored_from_t": split,
        "nees_bounds_95_single_run": list(anees_bounds(3, 1)),
        "nees_in_bounds_threshold": float(chi2_ppf(0.95, 3)),
        "landmark_robots": sorted(REGIMES[regime] or data.robots),
        "note": "SL of a robot without landmark access is its dead reckoning; CCL/DCL use "
        "robot-robot measurements only, the -LM variants add landmarks (REGIMES).",
    }


def _comm(method, robots: int, duration: float, proto: MrclamProtocol) -> dict:
    """The method's link figures; for DCL also its event-triggered exchange against a continuous
    broadcast of every robot's belief."""
    comm = dict(method.comm_stats())
    if "bytes" in comm:
        rate = comm["bytes"] / duration
        size = StateBroadcast.size()
        comm["bytes_per_s"] = rate
        comm["broadcast_bytes_per_s"] = robots * proto.broadcast_hz * size
        comm["reduction_vs_broadcast"] = bandwidth_reduction(rate, robots, proto.broadcast_hz, size)
    return comm


def _plot(out: pathlib.Path, data: mrclam.MrclamDataset, t0: float, t1: float, tracks, split):
    """trajectories.png, errors.png, nees.png (eval.mrclam_plots): one panel per method."""
    from dcl_hil.eval.mrclam_plots import save_mrclam

    truth = {}
    for n, rd in data.robots.items():
        gt = rd.groundtruth[(rd.groundtruth[:, 0] >= t0) & (rd.groundtruth[:, 0] <= t1)]
        truth[n] = Trajectory(gt[:, 0], gt[:, 1:4])
    save_mrclam(out, truth, tracks, t0, np.array(list(data.landmarks.values())), split)
