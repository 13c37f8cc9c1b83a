"""The whole lockstep bench with both nodes and all estimators vs physics-and-rays only.

`e2e_rtf`: one trial of the default scenario through `record_trial` (world, every firmware mock,
timed wires, RPLIDAR/MD49 drivers, odometry, front end, association) plus every method replayed
on it (`evaluate`, all seven), timed as simulated seconds per wall second. `physics only` is the
emulator benchmark's world with the same rays and no devices (`bench_emulator.physics_only`).
Runs alternate; the figure is the median of the pairs' ratios.
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.bench_emulator import physics_only
from dcl_hil.estimator import METHODS
from dcl_hil.experiment.evaluate import evaluate
from dcl_hil.experiment.trial import record_trial
from dcl_hil.link import LinkConfig
from dcl_hil.scenario import load_scenario

REPEATS = 3


def e2e() -> float:
    scenario = load_scenario("paper-experiment")
    started = time.perf_counter()
    record = record_trial(scenario, 0, seed=1)
    evaluate(record, METHODS, LinkConfig.from_scenario(scenario.link), link_seed=1)
    return scenario.protocol.duration / (time.perf_counter() - started)


def run() -> dict[str, float]:
    duration = load_scenario("paper-experiment").protocol.duration
    ratios, full, phys = [], [], []
    for _ in range(REPEATS):
        p = physics_only(duration - 2.0)
        f = e2e()
        phys.append(p)
        full.append(f)
        ratios.append(f / p)
    return {
        "e2e_rtf": float(np.median(full)),
        "e2e_physics_only_rtf": float(np.median(phys)),
        "e2e_rtf_over_physics_only": float(np.median(ratios)),
    }
