"""Estimator cost: a DCL agent's prediction + relative update vs the CCL joint update (100 robots),
and the CPU time of the full MRCLAM dataset-6 run of all seven methods.

Both sides are measured in this run on the same machine, on a team of 100 robots in which the
observer has met every other robot once (99 correlated partners, so the DCL agent's factor work
and the CCL's 300×300 covariance are both at full size), per filter step of the team:
- CCL centre: the predictions of all 100 robots (each robot's odometry reaches the centre every
  step) + one joint relative update, through `process`;
- DCL agent: the observer's node (`DCL(local={1})` on its own link endpoint, the product's node
  defaults) for the same step, through `process` and `poll` as a deployment runs it: its
  prediction (all 99 factors) + its side of the exchange: the ObservationNotice, the
  FactorSnapshot's decoding (the observed robot's 98 factor rows), the joint update, in the
  exact mode (the default) the ThirdPartyUpdate broadcast with 98 rows, the FactorReply, and its
  own copy of the broadcast. The other two roles run on their own nodes in the same loop, each
  timed separately: the observed robot (prediction, rebuild at t, snapshot, reply) and one
  third party (prediction, the broadcast's decoding and its row). Luft's mode
  (`third_party="luft"`) has no rows and no third-party work.
`dcl_exchange_vs_ccl_update_speedup_100_robots`: the CCL step over the three roles' nodes
together (the whole exchange's agent work, one of the 98 receives): what one process would pay
to host all three roles.
`dcl_agent_update_growth_100_over_10`: the DCL agent figure at 100 robots over 10 robots (99
÷ 9 correlated partners); issue 14 asks ≤ 1.5 (cost independent of the team).
`dcl_agent_vs_ccl_single_update_speedup_100_robots` charges the CCL with one robot's prediction
only (the centre's cost per relative measurement, ignoring the other robots' predictions).
`dcl_team_sim_vs_ccl_update_speedup_100_robots`: the whole team in one in-process `DCL` (no
link model; in the exact mode all 98 third parties' updates) against that CCL.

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
from dcl_hil.estimator.dcl import DCL
from dcl_hil.estimator.events import FilterConfig, OdometryInput, RobotObservation
from dcl_hil.estimator.link import DirectLink
from dcl_hil.estimator.messages import from_ns, to_ns
from dcl_hil.link.hub import LinkHub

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


def _tick(t: float, dt: float) -> float:
    """t + dt on the nanosecond grid the link's messages carry (as sensor stamps are): off it,
    every exchange would add a sub-ns prediction at the observer that the CCL never makes."""
    return from_ns(to_ns(t + dt))


def _warm(method, n: int) -> float:
    t = 0.0
    for k in range(2, n + 1):  # robot 1 meets everyone once
        t = _tick(t, 1e-3)
        method.process(RobotObservation(1, k, t, 5.0, 0.1, R))
    return t


def _team_cost(method, n: int, predicted: int = 1, reps: int = REPS) -> float:
    """Seconds per (odometry of `predicted` robots + relative update 1 observes 2)."""
    t = _warm(method, n)
    started = time.perf_counter()
    for _ in range(reps):
        t = _tick(t, 0.01)
        for r in range(1, predicted + 1):
            method.process(OdometryInput(r, t, 0.1, 0.01))
        method.process(RobotObservation(1, 2, t, 5.0, 0.1, R))
    return (time.perf_counter() - started) / reps


def _nodes(team: DCL, roles: tuple[int, ...]) -> list[DCL]:
    """One DCL node per robot in `roles` (observer, observed, third party), each on its own
    endpoint of one zero-latency link and with the product's node defaults (`local={r}`, a
    link, so a history of `reply_timeout`), holding its agent as the warmed team left it."""
    hub = LinkHub(DirectLink())
    nodes = []
    for r in roles:
        node = DCL({r: team.initial[r]}, 0.0, team.config, link=hub.endpoint({r}), local={r})
        node.agents[r] = copy.deepcopy(team.agents[r])
        nodes.append(node)
    return nodes


def _role_costs(dcl, n: int, reps: int = REPS) -> np.ndarray:
    """Seconds per filter step spent by each of three nodes, (observer, observed, one third
    party), while robot 1 measures robot 2 once per step: each node's own prediction plus its
    part of the exchange through the product's code and messages: the observer's notice, the
    snapshot's decoding, the joint update, the ThirdPartyUpdate broadcast (exact mode) and the
    reply; the observed robot's rebuild at t, snapshot and reply; the third party's receive.
    Each node's `poll` is timed separately (whichever polls first drains the shared link)."""
    t = _warm(dcl, n)
    nodes = _nodes(dcl, (1, 2, 3))
    spent = np.zeros(3)
    clock = time.perf_counter
    for _ in range(reps):
        t = _tick(t, 0.01)
        for k, node in enumerate(nodes):
            started = clock()
            node.process(OdometryInput(k + 1, t, 0.1, 0.01))
            spent[k] += clock() - started
        started = clock()
        nodes[0].process(RobotObservation(1, 2, t, 5.0, 0.1, R))  # the notice
        spent[0] += clock() - started
        for k in (1, 0, 1, 2, 0):  # snapshot, joint + broadcast + reply, reply, rows, own copy
            started = clock()
            nodes[k].poll(t)
            spent[k] += clock() - started
    stats = [node.comm for node in nodes]
    assert stats[0]["exchanges"] == reps and not any(
        c[k] for c in stats for k in ("ci", "conflicts", "gaps", "tainted", "timeouts")
    ), stats
    return spent / reps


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
    rounds = []
    for _ in range(ROUNDS):  # alternating, so that load hits every side
        ccl = _team_cost(create("CCL", _team(N), 0.0, cfg), N, predicted=N, reps=30)
        roles = _role_costs(create("DCL", _team(N), 0.0, cfg), N)
        agent_10 = _role_costs(create("DCL", _team(10), 0.0, cfg), 10)[0]
        ccl_one = _team_cost(create("CCL", _team(N), 0.0, cfg), N, reps=100)
        team = _team_cost(create("DCL", _team(N), 0.0, cfg), N, reps=100)
        rounds.append(
            [
                roles[0] / agent_10,
                ccl / roles[0],
                ccl / roles.sum(),
                ccl_one / roles[0],
                ccl_one / team,
            ]
        )
    names = (
        "dcl_agent_update_growth_100_over_10",
        "dcl_agent_vs_ccl_update_speedup_100_robots",
        "dcl_exchange_vs_ccl_update_speedup_100_robots",
        "dcl_agent_vs_ccl_single_update_speedup_100_robots",
        "dcl_team_sim_vs_ccl_update_speedup_100_robots",
    )
    figures = dict(zip(names, np.median(rounds, axis=0).tolist(), strict=True))
    figures.update(_paper_trial())
    from dcl_hil.eval.mrclam_experiment import run_mrclam

    started = time.process_time()
    run_mrclam(DATA)
    figures["mrclam_d6_all_methods_cpu_s"] = time.process_time() - started
    return figures
