"""Estimator cost: a DCL agent's prediction + relative update vs the CCL joint update (100 robots),
and the CPU time of the full MRCLAM dataset-6 run of all seven methods.

Both sides are measured in this run on the same machine, on a team of 100 robots in which the
observer has met every other robot once (99 correlated partners, so the DCL agent's factor work
and the CCL's 300×300 covariance are both at full size), per filter step of the team:
- CCL centre: the predictions of all 100 robots (each robot's odometry reaches the centre every
  step) + one joint relative update, through `process`;
- DCL agent: the observer's prediction (`Agent.propagate`, all 99 factors) + its joint update
  (`DCL._joint`: rebuild Σ_ij, PD check, gate, Joseph, and the third-party step: in the exact
  mode, the default, building and encoding the one ThirdPartyUpdate broadcast with 98 rows) +
  the observed robot's snapshot (its 98 factor rows encoded, decoded by the observer) and its
  step 7 + one third party's decode of the broadcast and row update, on its own node. Luft's
  mode (`third_party="luft"`) has no rows and no third-party work. It excludes the simulated
  link, whose cost the team-level figure `dcl_team_sim_vs_ccl_update_speedup_100_robots`
  includes (the whole team in one process: in the exact mode all 98 third parties' updates).
`dcl_agent_update_growth_100_over_10`: the DCL agent figure at 100 robots over 10 robots (99
÷ 9 correlated partners); issue 14 asks ≤ 1.5 (cost independent of the team).
`dcl_agent_vs_ccl_single_update_speedup_100_robots` charges the CCL with one robot's prediction
only (the centre's cost per relative measurement, ignoring the other robots' predictions).

`paper_trial_evaluate_over_physics`: wall time of `evaluate` (all seven methods, as the e2e
benchmark replays them) on trial 0 of paper-experiment, over the physics-only world's wall time
for the same simulated span (`bench_emulator.physics_only`, rays included), alternating, median.
The trial is recorded once; the first `evaluate` (imports, scipy.optimize ≈ 0.3 s) is not
counted. Issue 6: an estimator worker running beside the physics needs this well under 1.
`paper_trial_evaluate_rtf` is the same `evaluate` as simulated seconds per wall second.
"""

from __future__ import annotations

import copy
import pathlib
import time

import numpy as np

from dcl_hil.estimator import METHODS, create
from dcl_hil.estimator.dcl import DCL, Pending
from dcl_hil.estimator.events import FilterConfig, OdometryInput, RobotObservation
from dcl_hil.estimator.messages import FactorSnapshot, decode, from_ns, to_ns, tri

DATA = (
    pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "mrclam" / "MRCLAM_Dataset6"
)
R = np.diag([0.05**2, 0.02**2])
N = 100
REPS = 100
ROUNDS = 5


def _team(n: int):
    rng = np.random.default_rng(0)
    return {r: (np.array([rng.uniform(0, 20), rng.uniform(0, 20), 0.0]), 0.01 * np.eye(3))
            for r in range(1, n + 1)}  # fmt: skip


def _warm(method, n: int) -> float:
    t = 0.0
    for k in range(2, n + 1):  # robot 1 meets everyone once
        t += 1e-3
        method.process(RobotObservation(1, k, t, 5.0, 0.1, R))
    return t


def _team_cost(method, n: int, predicted: int = 1, reps: int = REPS) -> float:
    """Seconds per (odometry of `predicted` robots + relative update 1 observes 2)."""
    t = _warm(method, n)
    started = time.perf_counter()
    for _ in range(reps):
        t += 0.01
        for r in range(1, predicted + 1):
            method.process(OdometryInput(r, t, 0.1, 0.01))
        method.process(RobotObservation(1, 2, t, 5.0, 0.1, R))
    return (time.perf_counter() - started) / reps


def _agent_cost(dcl, n: int) -> float:
    """Seconds per exchange of the agents' own work: the observer's prediction + joint update
    (building and encoding the third-party broadcast in exact mode), the observed robot's
    snapshot (rows encoded, decoded by the observer) and its step 7, and one third party's
    decode and row update, that third party hosted on its own node as in a deployment."""
    t = _warm(dcl, n)
    i, j = dcl.agents[1], dcl.agents[2]
    third = DCL({3: dcl.initial[3]}, 0.0, dcl.config, local={3})
    third.agents[3] = copy.deepcopy(dcl.agents[3])  # its factors and pair versions after _warm
    t_ns = to_ns(t)
    started = time.perf_counter()
    for k in range(REPS):
        i.propagate(0.01, 0.1, 0.01)
        version, rows = dcl._snapshot_rows(j, 1)
        sigma = tuple(j.sigma.get(1, np.zeros((3, 3))).reshape(-1))
        snap = FactorSnapshot(2, 1, k, t_ns, x=tuple(j.x), P=tri(j.P), sigma=sigma,
                              version=version, rows=rows)  # fmt: skip
        snap = decode(snap.to_bytes())
        pending = Pending("observer", 2, k, from_ns(t_ns), {}, np.array([5.0, 0.1]), R)
        P_prior = j.P
        _, xj, Pjj, new_ids = dcl._joint(i, snap, pending, 0.0)
        j.x, j.P = xj, Pjj
        dcl._observed_factors(j, 1, P_prior, new_ids)
        for _, _, _, payload in dcl.link.deliver(np.inf):  # the broadcast, at robot 3's node
            third._on_third_party(decode(payload), t)
    assert not any(third.comm[k] for k in ("conflicts", "gaps", "tainted")) and not dcl.comm["ci"]
    return (time.perf_counter() - started) / REPS


def _median_ratio(numerator, denominator, rounds: int = ROUNDS) -> float:
    """Median over alternating rounds of numerator()/denominator(): load hits both sides."""
    return float(np.median([numerator() / denominator() for _ in range(rounds)]))


def _paper_trial(rounds: int = ROUNDS) -> dict[str, float]:
    from benchmarks.bench_emulator import physics_only
    from dcl_hil.experiment.evaluate import evaluate
    from dcl_hil.experiment.trial import record_trial
    from dcl_hil.link import LinkConfig
    from dcl_hil.scenario import load_scenario

    scenario = load_scenario("paper-experiment")
    record = record_trial(scenario, 0, seed=1)
    link = LinkConfig.from_scenario(scenario.link)
    seconds = scenario.protocol.duration - 2.0  # as bench_e2e compares them

    def evaluate_s() -> float:
        started = time.perf_counter()
        evaluate(record, list(METHODS), link, link_seed=1)
        return time.perf_counter() - started

    evaluate_s()
    ratios, rtf = [], []
    for _ in range(rounds):
        physics_s = seconds / physics_only(seconds)
        spent = evaluate_s()
        ratios.append(spent / physics_s)
        rtf.append(scenario.protocol.duration / spent)
    return {
        "paper_trial_evaluate_over_physics": float(np.median(ratios)),
        "paper_trial_evaluate_rtf": float(np.median(rtf)),
    }


def run() -> dict[str, float]:
    cfg = FilterConfig(gate=None, input_mode="interval")

    def ccl_step() -> float:
        return _team_cost(create("CCL", _team(N), 0.0, cfg), N, predicted=N, reps=30)

    def ccl_one() -> float:
        return _team_cost(create("CCL", _team(N), 0.0, cfg), N, reps=100)

    def dcl_team() -> float:
        return _team_cost(create("DCL", _team(N), 0.0, cfg), N, reps=100)

    def dcl_agent() -> float:
        return _agent_cost(create("DCL", _team(N), 0.0, cfg), N)

    def dcl_agent_10() -> float:
        return _agent_cost(create("DCL", _team(10), 0.0, cfg), 10)

    figures = {
        "dcl_agent_update_growth_100_over_10": _median_ratio(dcl_agent, dcl_agent_10),
        "dcl_agent_vs_ccl_update_speedup_100_robots": _median_ratio(ccl_step, dcl_agent),
        "dcl_agent_vs_ccl_single_update_speedup_100_robots": _median_ratio(ccl_one, dcl_agent),
        "dcl_team_sim_vs_ccl_update_speedup_100_robots": _median_ratio(ccl_one, dcl_team),
    }
    figures.update(_paper_trial())
    from dcl_hil.eval.mrclam_experiment import run_mrclam

    started = time.process_time()
    run_mrclam(DATA)
    figures["mrclam_d6_all_methods_cpu_s"] = time.process_time() - started
    return figures
