"""The main job's throughput: the default `dcl-hil run` against what PyBullet alone allows here.

`run_wall_over_physics_limit`: wall time of `dcl-hil run` as a user types it (10 trials, all
methods, all outputs, a fresh process: imports included) ÷ (the same 10 trials' physics-and-rays
time ÷ this machine's cores). The physics-and-rays time of a trial is the emulator benchmark's
`physics_only` world over that trial's velocity profile (the same rays, no devices), timed whole:
the world's set-up, every step of the trial's duration (no rays during the lidar's 2 s spin-up,
as in a trial) and its close; the scenario's parsing is left out. It is measured for all 10
trials before and after the run and averaged, so a change in the machine's load hits both sides
alike. 1.0 would be every core stepping physics from the first second to the last.

Beside it: `run_physics_parallel_s`, the same 10 physics-only trials spread over the cores at
once (local processes, as `dcl-hil run` spreads its trials), and `run_physics_parallel_speedup`,
the serial physics time over that: what the cores give at once, against the `cores` the limit
assumes (on a virtual machine two busy vCPUs may share one physical core's resources).
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import tempfile
import time

from benchmarks.bench_emulator import WARMUP, physics_only
from dcl_hil.experiment.executor import LocalProcesses, cores
from dcl_hil.scenario import load_scenario

REPO = pathlib.Path(__file__).resolve().parents[1]


def trial_physics_seconds(k: int) -> float:
    """Physics-and-rays wall seconds of trial `k` of the default scenario, set-up to close."""
    started = time.perf_counter()
    duration = load_scenario().protocol.duration
    parse = time.perf_counter() - started  # `physics_only` parses the scenario once too
    started = time.perf_counter()
    physics_only(duration - WARMUP, k)
    return time.perf_counter() - started - parse


def physics_seconds() -> float:
    """Every trial of the default scenario's physics-and-rays time, one after another."""
    return sum(trial_physics_seconds(k) for k in range(len(load_scenario().trials)))


def physics_parallel_seconds() -> float:
    """Wall seconds of the same trials' physics spread over the cores (one process each)."""
    trials = [(k,) for k in range(len(load_scenario().trials))]
    started = time.perf_counter()
    LocalProcesses(cores()).map(trial_physics_seconds, trials)
    return time.perf_counter() - started


def run_wall() -> float:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "dcl_hil", "run", "--out", f"{tmp}/out"],
                       cwd=tmp, env=env, check=True, capture_output=True, timeout=1800)  # fmt: skip
        return time.perf_counter() - started


def run() -> dict[str, float]:
    before, parallel_before = physics_seconds(), physics_parallel_seconds()
    wall = run_wall()
    physics = (before + physics_seconds()) / 2
    parallel = (parallel_before + physics_parallel_seconds()) / 2
    limit = physics / cores()
    return {
        "run_wall_s": wall,
        "run_physics_limit_s": limit,
        "run_wall_over_physics_limit": wall / limit,
        "run_physics_parallel_s": parallel,
        "run_physics_parallel_speedup": physics / parallel,
    }


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key:40s} {value:10.3f}")
