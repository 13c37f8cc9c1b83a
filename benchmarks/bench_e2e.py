"""The whole lockstep bench with both nodes and all estimators vs physics-and-rays only.

`e2e_rtf`: one trial of the default scenario through `run_trial` — world, every firmware mock,
timed wires, RPLIDAR/MD49 drivers and odometry in lockstep; the front end, association, the
observer's filter and all seven methods in the worker process beside it (`experiment.pipeline`),
fed the same samples — timed as simulated seconds per wall second, from the call to the result.
`physics only` is the emulator benchmark's world with the same rays and no devices
(`bench_emulator.physics_only`). Runs alternate; the figure is the median of the pairs' ratios.

The worker uses the machine's second core, so the wall-clock ratio is not a CPU ratio:
`e2e_cpu_over_physics_only` is the CPU time of both processes per simulated second over the
physics-only world's, reported beside it (lower is better; 1.0 would mean no host cost at all).
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks.bench_emulator import physics_only
from dcl_hil.estimator import METHODS
from dcl_hil.experiment.pipeline import run_trial
from dcl_hil.link import LinkConfig
from dcl_hil.scenario import load_scenario

REPEATS = 3


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def e2e() -> tuple[float, float]:
    """(real-time factor, CPU seconds per simulated second) of one whole trial."""
    scenario = load_scenario("paper-experiment")
    link = LinkConfig.from_scenario(scenario.link)
    cpu, started = _cpu(), time.perf_counter()
    run_trial(scenario, 0, METHODS, link, seed=1, link_seed=1)
    wall, cpu = time.perf_counter() - started, _cpu() - cpu
    duration = scenario.protocol.duration
    return duration / wall, cpu / duration


def run() -> dict[str, float]:
    duration = load_scenario("paper-experiment").protocol.duration
    ratios, cpu_ratios, full, phys = [], [], [], []
    for _ in range(REPEATS):
        cpu = _cpu()
        p = physics_only(duration - 2.0)
        p_cpu = (_cpu() - cpu) / (duration - 2.0)  # includes world set-up: a little pessimistic
        f, f_cpu = e2e()
        phys.append(p)
        full.append(f)
        ratios.append(f / p)
        cpu_ratios.append(f_cpu / p_cpu)
    return {
        "e2e_rtf": float(np.median(full)),
        "e2e_physics_only_rtf": float(np.median(phys)),
        "e2e_rtf_over_physics_only": float(np.median(ratios)),
        "e2e_cpu_over_physics_only": float(np.median(cpu_ratios)),
    }


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key:40s} {value:10.3f}")
