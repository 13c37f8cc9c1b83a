"""`dcl-hil run`: every trial through the byte path, every method on the same data, all outputs.

Each trial is one task (`trial_task`) for an executor (`experiment.executor`: this process, local
processes, Ray): `run_trial` — the bench and the nodes' drivers in lockstep, the perception and
every method fed the same events (the same results as `record_trial` → `evaluate`). Metrics
pool the evaluation epochs of all trials per robot (the paper's Table I is over its 10 trials);
`trials` keeps each trial's own figures. Consistency across trials is the ANEES per epoch
against the two-sided χ² bounds for the number of trials (Bar-Shalom §5.4).
Outputs of the first trial (plots, bag, TUM files) show one run in full; when the trials run
elsewhere (local processes, Ray), they are written here as soon as the first trial is back, while
the others still run, and matplotlib and the bag writer load only then (never in a trial's process).
With `initial_frames="unknown"` the unknown-frames variants run on the same trials and are
scored beside the known rows (`metrics["unknown_frames"]`, `eval.alignment`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dcl_hil.estimator import METHODS
from dcl_hil.estimator.messages import StateBroadcast
from dcl_hil.eval.alignment import frames_section
from dcl_hil.eval.metrics import anees_bounds, errors, method_metrics, nees
from dcl_hil.eval.report import comm_section, write_table_md
from dcl_hil.eval.trajectory import Trajectory
from dcl_hil.eval.tum import write_tum_set
from dcl_hil.experiment.evaluate import TrialResult
from dcl_hil.experiment.executor import Executor, InProcess, LocalProcesses, cores
from dcl_hil.experiment.outdir import Progress, StagedOutput, Writer
from dcl_hil.experiment.pipeline import run_trial
from dcl_hil.link import LinkConfig
from dcl_hil.scenario import Scenario

if TYPE_CHECKING:  # the bag writer (rosbags) loads only to write the first trial's bag
    from dcl_hil.eval.bags import RobotRecord

DEFAULT_METHODS: tuple[str, ...] = tuple(METHODS)


def pooled_metrics(results: Sequence[TrialResult], method: str) -> dict:
    """Table I figures over the epochs of all trials, per robot and team."""
    robots = sorted(results[0].runs[method].estimates)
    estimates, truth = {}, {}
    for r in robots:
        xs = np.concatenate([res.runs[method].estimates[r][0] for res in results])
        Ps = np.concatenate([res.runs[method].estimates[r][1] for res in results])
        poses = np.concatenate([res.truth()[r] for res in results])
        estimates[r] = (xs, Ps)
        truth[r] = (poses, np.ones(len(poses), bool))
    return method_metrics(estimates, truth)


def anees_consistency(results: Sequence[TrialResult], method: str) -> dict:
    """ANEES per epoch over trials vs the 95 % two-sided bounds for that many runs."""
    n = min(len(res.eval_times) for res in results)
    out = {}
    lo, hi = anees_bounds(3, len(results))
    for r in sorted(results[0].runs[method].estimates):
        eps = []
        for res in results:
            x, P = res.runs[method].estimates[r]
            eps.append(nees(errors(x[:n], res.truth()[r][:n]), P[:n]))
        anees = np.mean(eps, axis=0)
        out[f"robot{r}"] = {
            "anees": float(np.mean(anees)),
            "anees_in_bounds": float(np.mean((anees >= lo) & (anees <= hi))),
            "bounds": [lo, hi],
        }
    return out


def _add(total: dict, part: dict) -> None:
    """Add numeric leaves of `part` into `total` (nested dicts alike; None counts as absent)."""
    for key, value in part.items():
        if isinstance(value, dict):
            _add(total.setdefault(key, {}), value)
        elif isinstance(value, (int, float)) and not key.endswith("_delay_s"):
            total[key] = total.get(key, 0) + value


def _link_totals(results: Sequence[TrialResult], method: str) -> dict:
    """The method's link counters summed over trials (delays are per trial: see per_trial)."""
    totals: dict = {}
    for res in results:
        _add(totals, res.runs[method].link)
    return totals


def build_metrics(
    scenario: Scenario, results: Sequence[TrialResult], link: LinkConfig, link_name: str
) -> dict:
    methods = list(results[0].runs)
    duration = sum(res.record.duration for res in results)
    metrics: dict = {
        "scenario": scenario.name,
        "trials": len(results),
        "link": link_name,
        "methods": {m: pooled_metrics(results, m) for m in methods},
        "consistency": {m: anees_consistency(results, m) for m in methods},
        "accounting": {m: _sum_accounting(results, m) for m in methods},
    }
    link_stats = {m: _link_totals(results, m) for m in methods if results[0].runs[m].link}
    metrics["comm"] = comm_section(
        link_stats,
        duration,
        broadcast_robots=len(scenario.robots),
        broadcast_rate_hz=scenario.robots[0].encoders.rate_hz,
        broadcast_message_bytes=StateBroadcast.size(),
    )
    metrics["per_trial"] = [
        {
            "trial": res.record.trial,
            "seed": res.record.seed,
            "counts": dict(res.record.counts),
            "wire_bytes": res.record.wire_bytes,
            "methods": {
                m: {
                    "rmse_pos": _rmse_pos(res, m),
                    "comm": res.runs[m].comm,
                    "link": res.runs[m].link,
                }
                for m in methods
            },
        }
        for res in results
    ]
    if results[0].frames:
        metrics["unknown_frames"] = frames_section(results, list(results[0].frames))
    return metrics


def _rmse_pos(res: TrialResult, method: str) -> dict[str, float]:
    out = {}
    for r, (x, _) in res.runs[method].estimates.items():
        e = errors(x, res.truth()[r])
        out[f"robot{r}"] = float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))
    return out


def _sum_accounting(results: Sequence[TrialResult], method: str) -> dict:
    total: dict = {}
    for res in results:
        for kind, counts in res.runs[method].accounting.items():
            if isinstance(counts, dict):
                bucket = total.setdefault(kind, Counter())
                bucket.update({k: v for k, v in counts.items() if isinstance(v, (int, float))})
    return {k: dict(v) for k, v in total.items()}


def _robot_records(scenario: Scenario, first: TrialResult, truth, estimates) -> list[RobotRecord]:
    """One bag record per robot of the first trial; a laser mount only where there is a lidar."""
    from dcl_hil.eval.bags import RobotRecord

    records = []
    for k, robot in enumerate(scenario.robots):
        rid = k + 1
        odo = first.record.odometry.get(rid, [])
        odom = None
        if odo:
            odom = Trajectory(
                np.array([o.t for o in odo]),
                np.array([[o.x, o.y, o.theta] for o in odo]),
                twist=np.array([[o.v, o.w] for o in odo]),
            )
        mount = robot.lidar
        records.append(
            RobotRecord(
                rid,
                scans=first.record.scans.get(rid, []),
                odom=odom,
                ground_truth=truth[rid],
                estimates={m: e[rid] for m, e in estimates.items()},
                laser_mount=(mount.x, mount.y, mount.yaw) if mount else None,
            )
        )
    return records


def output_writers(
    scenario: Scenario, results: Sequence[TrialResult], metrics: dict
) -> list[Writer]:
    """metrics.json, table.md, then the first trial's outputs (`first_trial_writers`): the
    results first, so a late failure (see `outdir`) costs the least."""
    return [*result_writers(metrics), *first_trial_writers(scenario, results[0])]


RESULT_OUTPUTS = 2  # what `result_writers` writes


def result_writers(metrics: dict) -> list[Writer]:
    """metrics.json and table.md."""
    text = json.dumps(metrics, indent=2, sort_keys=True) + "\n"
    return [
        ("metrics.json", lambda d: (d / "metrics.json").write_text(text)),
        ("table.md", lambda d: write_table_md(d / "table.md", metrics)),
    ]


def first_trial_writers(scenario: Scenario, first: TrialResult, pool: bool = True) -> list[Writer]:
    """Plots, run.mcap bag and TUM files of the first trial. With `pool` the figures are drawn
    in local processes, one per core (matplotlib is most of the writing time); without, here
    (while the cores run the other trials)."""
    from dcl_hil.eval import plots
    from dcl_hil.eval.bags import write_run_bag

    truth, estimates = first.trajectories()
    room = scenario.room
    tf_method = "DCL" if "DCL" in estimates else next(iter(estimates))
    tum = {(r, "gt"): (tr.t, tr.pose) for r, tr in truth.items()}
    for m, per_robot in estimates.items():
        for r, tr in per_robot.items():
            tum[(r, m)] = (tr.t, tr.pose)
    return [
        ("plots", lambda d: plots.save_all(
            d,
            truth,
            estimates,
            pool=LocalProcesses(cores()) if pool else None,
            room=(0.0, 0.0, room.width, room.length),
            obstacles=[(b.x, b.y, b.size_x, b.size_y) for b in room.obstacles],
            landmarks=[(lm.x, lm.y) for lm in scenario.landmarks],
        )),
        ("run/run.mcap", lambda d: write_run_bag(
            d / "run",
            _robot_records(scenario, first, truth, estimates),
            tf_method=tf_method,
            range_min=scenario.lidar.min_range,
            range_max=scenario.lidar.max_range,
        )),
        ("tum/", lambda d: write_tum_set(d / "tum", tum)),
    ]  # fmt: skip


def _cpu_seconds() -> float:
    """CPU time of this process and of its finished workers (local processes only)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def trial_task(
    scenario: Scenario,
    trial: int,
    methods: Sequence[str],
    link: LinkConfig,
    seed: int | None,
    ccl_late: str,
    pipeline: bool,
    keep_samples: bool,
    initial_frames: str = "known",
) -> TrialResult:
    """One trial, wherever an executor runs it: `run_trial`, without the scans, odometry and
    events unless `keep_samples` (only the first trial's make outputs; the metrics never use
    them, so the rest stay where they were made)."""
    result = run_trial(scenario, trial, methods, link, seed=seed, ccl_late=ccl_late,
                       parallel=pipeline, initial_frames=initial_frames)  # fmt: skip
    if not keep_samples:
        result.record = dataclasses.replace(result.record, events=[], scans={}, odometry={})
    return result


def run_experiment(
    scenario: Scenario,
    *,
    trials: int | None = None,
    seed: int | None = None,
    methods: Sequence[str] = DEFAULT_METHODS,
    link: LinkConfig,
    link_name: str = "scenario",
    out: Path | StagedOutput | None = None,
    progress: Callable[[int], None] | None = None,
    write_progress: Progress | None = None,
    ccl_late: str = "drop",
    parallel: bool = True,
    initial_frames: str = "known",
    executor: Executor | None = None,
) -> dict:
    """Run the first `trials` trials (default: all of the scenario's) and return the metrics.

    `out` (a folder, or one the caller claimed already) is claimed before the first trial
    (`outdir.StagedOutput`: a bad folder is a `ConfigError` at once) and filled only when every
    trial has run. The trials run on `executor` (default: this process), in any order; the
    results are the same whichever runs them. With `parallel`, a trial whose executor leaves a
    core of this machine idle runs its estimators in a worker process beside its bench
    (`experiment.pipeline`); the results are the same either way. When the trials run
    elsewhere, the first trial's outputs are written as soon as it is back, beside the others
    (`cpu_s` leaves that writing out: it is the trials' CPU time)."""
    count = scenario.trial_count(trials)
    executor = executor or InProcess()
    pipeline = parallel and min(executor.jobs, count) < cores()
    with contextlib.ExitStack() as stack:
        if isinstance(out, Path):
            out = StagedOutput(out)
        stage = None if out is None else stack.enter_context(out)
        started = _cpu_seconds()
        tasks = [
            (scenario, k, tuple(methods), link, None if seed is None else seed + k, ccl_late,
             pipeline, k == 0, initial_frames)
            for k in range(count)
        ]  # fmt: skip
        finished, ahead, writing = 0, False, 0.0
        overlap = stage is not None and min(executor.jobs, count) > 1

        def done(k: int, result: TrialResult) -> None:
            nonlocal finished, ahead, writing
            finished += 1
            if progress is not None:
                progress(finished)
            if k == 0 and overlap and finished < count:  # the other cores still run trials
                cpu = _cpu_seconds()
                first = first_trial_writers(scenario, result, pool=False)
                stage.write(first, write_progress, later=RESULT_OUTPUTS)
                ahead, writing = True, _cpu_seconds() - cpu

        results = executor.map(trial_task, tasks, done)
        metrics = build_metrics(scenario, results, link, link_name)
        metrics["ccl_late"] = ccl_late
        metrics["cpu_s"] = _cpu_seconds() - started - writing
        if stage is not None:
            rest = result_writers(metrics) if ahead else output_writers(scenario, results, metrics)
            stage.commit(rest, write_progress)
    return metrics
