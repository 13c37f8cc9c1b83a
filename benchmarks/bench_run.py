"""The main job's throughput: the default `dcl-hil run` against what PyBullet alone allows here.

`run_wall_over_physics_limit`: wall time of `dcl-hil run` as a user types it (10 trials, all
methods, all outputs, a fresh process: imports included) ÷ (the same 10 trials' physics-and-rays
time ÷ this machine's cores). The physics-and-rays time of a trial is the emulator benchmark's
`physics_only` world over that trial's velocity profile (the same rays, no devices), timed after
its 2 s warm-up and scaled to the trial's duration; it is measured for all 10 trials before and
after the run and averaged, so a change in the machine's load hits both sides alike. 1.0 would be
every core stepping physics from the first second to the last.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import tempfile
import time

from benchmarks.bench_emulator import WARMUP, physics_only
from dcl_hil.experiment.executor import cores
from dcl_hil.scenario import load_scenario

REPO = pathlib.Path(__file__).resolve().parents[1]


def physics_seconds() -> float:
    """Physics-and-rays wall seconds of every trial of the default scenario, one after another."""
    scenario = load_scenario()
    duration = scenario.protocol.duration
    return sum(duration / physics_only(duration - WARMUP, k) for k in range(len(scenario.trials)))


def run_wall() -> float:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "dcl_hil", "run", "--out", f"{tmp}/out"],
                       cwd=tmp, env=env, check=True, capture_output=True, timeout=1800)  # fmt: skip
        return time.perf_counter() - started


def run() -> dict[str, float]:
    before = physics_seconds()
    wall = run_wall()
    physics = (before + physics_seconds()) / 2
    limit = physics / cores()
    return {
        "run_wall_s": wall,
        "run_physics_limit_s": limit,
        "run_wall_over_physics_limit": wall / limit,
    }


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key:40s} {value:10.3f}")
