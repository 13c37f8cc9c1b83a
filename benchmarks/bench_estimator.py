"""Estimator cost: a DCL agent's prediction + relative update vs the CCL joint update (100 robots),
and the CPU time of the full MRCLAM dataset-6 run of all seven methods.

Both sides of the speedup are measured in this run on the same machine: per-operation time of
(one agent prediction + one DCL relative update, observer side, incl. message encoding) against
(one CCL joint prediction of one robot + one joint relative update) on a 300-state team.
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

from dcl_hil.estimator import create
from dcl_hil.estimator.events import FilterConfig, OdometryInput, RobotObservation

DATA = (
    pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "mrclam" / "MRCLAM_Dataset6"
)
R = np.diag([0.05**2, 0.02**2])


def _team(n: int):
    rng = np.random.default_rng(0)
    return {r: (np.array([rng.uniform(0, 20), rng.uniform(0, 20), 0.0]), 0.01 * np.eye(3))
            for r in range(1, n + 1)}  # fmt: skip


def _cost(method, n: int, reps: int) -> float:
    """Seconds per (prediction of robot 1 + relative update 1 observes 2), gate off."""
    t = 0.0
    for k in range(2, n + 1):  # robot 1 has met everyone once: 99 correlated partners
        t += 1e-3
        method.process(RobotObservation(1, k, t, 5.0, 0.1, R))
    started = time.perf_counter()
    for _ in range(reps):
        t += 0.01
        method.process(OdometryInput(1, t, 0.1, 0.01))
        method.process(RobotObservation(1, 2, t, 5.0, 0.1, R))
    return (time.perf_counter() - started) / reps


def run() -> dict[str, float]:
    n = 100
    cfg = FilterConfig(gate=None, input_mode="interval")
    ccl = _cost(create("CCL", _team(n), 0.0, cfg), n, 200)
    dcl = _cost(create("DCL", _team(n), 0.0, cfg), n, 200)
    figures = {"dcl_agent_vs_ccl_update_speedup_100_robots": ccl / dcl}
    from dcl_hil.eval.mrclam_experiment import run_mrclam

    started = time.process_time()
    run_mrclam(DATA)
    figures["mrclam_d6_all_methods_cpu_s"] = time.process_time() - started
    return figures
