"""Trials as Ray tasks on a local cluster against the local process executor, on the same cores.

`ray_local_throughput_over_local_executor`: trials per second of `RayTasks` on a Ray cluster
this benchmark starts on 127.0.0.1 (one CPU per core, no dashboard, no usage statistics) ÷
trials per second of `LocalProcesses` (forked, one per core), the same trials of a shortened
`paper-experiment` (`TRIALS` trials of `STEPS` steps, ≈ 5 simulated s, every method, the whole byte
path) through `run.trial_task`, as `dcl-hil run` hands them out. Each side is timed from the
`map` call to the last result, on a fresh pool or a freshly started cluster, as a command meets
them: a Ray worker is a new interpreter that imports the trial code (as Ray starts it, while the
cluster is still coming up: `executor.PRELOAD`) and PyBullet, a forked process inherits what
this process imported. The cluster's own start and stop (`ray_local_start_s`) are reported
apart, and so is a second round on the same, now warm, workers
(`ray_local_warm_throughput_over_local_executor`), which is what a sweep of many trials sees.
`ray_local_with_start_throughput_over_local_executor` counts the cluster's start too, so work
moved from the trials into the start cannot pass for a gain. The local side runs first and last,
averaged, so a change in the machine's load hits both.
"""

from __future__ import annotations

import dataclasses
import os
import time

from dcl_hil.estimator import METHODS
from dcl_hil.experiment.executor import LocalProcesses, RayTasks, cores
from dcl_hil.experiment.run import trial_task
from dcl_hil.link import LinkConfig
from dcl_hil.scenario import load_scenario

TRIALS = 8
STEPS = 30  # of the paper's 0.166 s: 5 s per trial (the packaged trials have 130)


def tasks() -> list[tuple]:
    scenario = load_scenario()
    protocol = dataclasses.replace(scenario.protocol, steps=STEPS)  # the same profiles, cut short
    scenario = dataclasses.replace(scenario, protocol=protocol)
    link = LinkConfig.from_scenario(scenario.link)
    return [(scenario, k, tuple(METHODS), link, None, "drop", False, False) for k in range(TRIALS)]


def timed_map(executor, work: list[tuple]) -> float:
    started = time.perf_counter()
    executor.map(trial_task, work)
    return time.perf_counter() - started


def run() -> dict[str, float]:
    work = tasks()
    jobs = cores()
    local = [timed_map(LocalProcesses(jobs), work)]
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    started = time.perf_counter()
    ray = RayTasks(None, jobs)  # a local cluster on 127.0.0.1, stopped by `close`
    start = time.perf_counter() - started
    try:
        cold = timed_map(ray, work)
        warm = timed_map(ray, work)
    finally:
        started = time.perf_counter()
        ray.close()
        stop = time.perf_counter() - started
    local.append(timed_map(LocalProcesses(jobs), work))
    local_s = sum(local) / len(local)
    return {
        "local_executor_trials_per_s": TRIALS / local_s,
        "ray_local_trials_per_s": TRIALS / cold,
        "ray_local_throughput_over_local_executor": local_s / cold,
        "ray_local_warm_throughput_over_local_executor": local_s / warm,
        "ray_local_with_start_throughput_over_local_executor": local_s / (start + cold),
        "ray_local_start_s": start,
        "ray_local_stop_s": stop,
    }


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key:48s} {value:10.3f}")
