"""Unknown initial frames in the product: robots start in their own frames and the team aligns
through the DCL exchanges (`estimator.framed_dcl`), in `dcl-hil run` and in `dcl-hil node`."""

from __future__ import annotations

import dataclasses
import math
import socket

import numpy as np
import pytest

from dcl_hil.cli import main as cli_main
from dcl_hil.errors import ConfigError
from dcl_hil.estimator.dcl import settle
from dcl_hil.estimator.events import FilterConfig, RobotObservation
from dcl_hil.estimator.framed_dcl import FramedDCL
from dcl_hil.estimator.frames import BootstrapConfig
from dcl_hil.estimator.models import ProcessNoise
from dcl_hil.eval.alignment import to_map
from dcl_hil.eval.metrics import errors, nees
from dcl_hil.eval.report import report_text
from dcl_hil.experiment.evaluate import evaluate
from dcl_hil.experiment.run import build_metrics
from dcl_hil.experiment.trial import record_trial
from dcl_hil.link import InMemoryLink, LinkConfig, LinkHub
from dcl_hil.node_config import in_frame, own_frames
from dcl_hil.node_runtime import NodeRuntime, NodeSpec
from dcl_hil.scenario import load_scenario
from tests.estimator_sim import simulate

CFG = FilterConfig(noise=ProcessNoise(0.02**2, 0.05**2), gate=9.21, input_mode="interval")
DT, STEPS = 0.125, 120  # 15 s
BOOT = BootstrapConfig(max_heading_std=math.radians(15), max_position_std=0.5)


def _own_frame_team():
    """A synthetic two-robot run (robot 1 sees robot 2 every other step) and each robot's own
    frame: its initial belief is moved there, nothing else (the events are frame-free)."""
    sim = simulate(np.random.default_rng(11), 2, STEPS, DT, CFG, lambda k: [(1, 2)] * (k % 2 == 0))
    frames = {1: np.array([3.0, -4.0, 2.5]), 2: np.array([-2.0, 1.5, -1.9])}
    initial = {r: (in_frame(frames[r], x0), P0) for r, (x0, P0) in sim.initial.items()}
    return sim, frames, initial


def _split_team(initial, link: InMemoryLink):
    hub = LinkHub(link)
    nodes = {
        r: FramedDCL(
            {r: initial[r]}, 0.0, CFG, link=hub.endpoint({r}), local={r}, reference=1,
            bootstrap=BOOT,
        )
        for r in (1, 2)
    }  # fmt: skip
    return nodes, hub


def _owner(ev) -> int:
    return ev.observer if isinstance(ev, RobotObservation) else ev.robot


def test_nodes_in_their_own_frames_align_through_the_exchanges_and_match_one_team() -> None:
    """The node path: each robot's FramedDCL alone, joined only by link endpoints, aligns robot 2
    into robot 1's frame; afterwards its belief, moved into the map with robot 1's frame only, is
    consistent with the truth, and the split team gives the one-process team's result."""
    sim, frames, initial = _own_frame_team()
    nodes, hub = _split_team(initial, InMemoryLink(LinkConfig(latency_s=0.01)))
    whole = FramedDCL(
        initial, 0.0, CFG, link=InMemoryLink(LinkConfig(latency_s=0.01)), reference=1,
        bootstrap=BOOT,
    )  # fmt: skip
    x2, P2 = [], []
    for k, t in enumerate(sim.times):
        for ev in (e for e in sim.events if (k == 0 or e.t > sim.times[k - 1]) and e.t <= t):
            nodes[_owner(ev)].process(ev)
            settle(nodes.values(), ev.t, hub.next_arrival)
            whole.process(ev)
        x, P = nodes[2].estimate(2)
        x2.append(x), P2.append(P)
    t_aligned = nodes[2].aligned_at[2]
    assert 0.0 < t_aligned < 5.0 and 1 in nodes[1].aligned_at and 2 not in nodes[1].aligned_at
    assert whole.aligned_at[2] == t_aligned
    np.testing.assert_allclose(x2[-1], whole.estimate(2)[0], atol=1e-9)
    counts = nodes[1].accounting.counts["robot"]
    assert counts["aligned"] == 1 and counts["aligning"] >= BOOT.min_observations - 1
    assert counts["fused"] > 20  # ordinary joint updates from then on
    after = sim.times > t_aligned + 0.2
    xm, Pm = to_map(frames[1], np.array(x2)[after], np.array(P2)[after])
    e = errors(xm, sim.truth[2][after])
    assert np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)) < 0.15
    assert np.mean(nees(e, Pm)) < 7.81  # χ²₃(0.95): not overconfident
    # before alignment robot 2's belief was in its own frame: far from the truth in robot 1's
    before = sim.times < t_aligned - 0.2
    xb = to_map(frames[1], np.array(x2)[before], np.array(P2)[before])[0]
    assert np.min(np.hypot(*(xb - sim.truth[2][before])[:, :2].T)) > 1.0


def test_a_lost_alignment_reply_is_aligned_again() -> None:
    """The aligning reply lost: robot 2 stays in its own frame (its snapshots do not carry
    IN_REFERENCE), so the observer aligns it again from the fixes it keeps."""
    sim, _, initial = _own_frame_team()
    link = InMemoryLink(LinkConfig(latency_s=0.01))
    nodes, hub = _split_team(initial, link)
    dropped = []
    send = link.send

    def drop_first_applied_reply(src, dst, payload, t):
        if src == 1 and payload[1] == 3 and payload[18] & 0x02 and not dropped:
            dropped.append(t)  # JointReply (type 3) with APPLIED: the aligning one
            return None
        return send(src, dst, payload, t)

    link.send = drop_first_applied_reply
    for ev in sim.events:
        nodes[_owner(ev)].process(ev)
        settle(nodes.values(), ev.t, hub.next_arrival)
    assert dropped and nodes[2].aligned_at[2] > dropped[0]
    assert nodes[1].accounting.counts["robot"]["aligned"] == 2


@pytest.fixture(scope="module")
def short_trial():
    """paper-experiment trial 3 cut to 6.6 s (robot 2 is in view from the start)."""
    full = load_scenario("paper-experiment")
    scenario = dataclasses.replace(full, protocol=dataclasses.replace(full.protocol, steps=40))
    return scenario, record_trial(scenario, 3)


def test_run_with_unknown_frames_aligns_scores_beside_known_and_leaves_known_alone(
    short_trial,
) -> None:
    scenario, record = short_trial
    link = LinkConfig.from_scenario(scenario.link)
    known = evaluate(record, ("DCL", "CCL"), link, link_seed=record.seed)
    unknown = evaluate(
        record, ("DCL", "CCL"), link, link_seed=record.seed, initial_frames="unknown"
    )
    again = evaluate(record, ("DCL", "CCL"), link, link_seed=record.seed, initial_frames="unknown")
    assert not known.frames and list(unknown.frames) == ["DCL"]
    for name, run in known.runs.items():  # the known rows are the same with or without
        for r, (x, P) in run.estimates.items():
            np.testing.assert_array_equal(x, unknown.runs[name].estimates[r][0])
            np.testing.assert_array_equal(P, unknown.runs[name].estimates[r][1])
        assert run.accounting == unknown.runs[name].accounting
    framed, repeat = unknown.frames["DCL"], again.frames["DCL"]
    for r in framed.estimates:  # deterministic for the trial's seed
        np.testing.assert_array_equal(framed.estimates[r][0], repeat.estimates[r][0])
    np.testing.assert_array_equal(framed.frames[2], own_frames(scenario, record.seed)[2])
    metrics = build_metrics(scenario, [unknown], link, "scenario")
    section = metrics["unknown_frames"]["DCL"]
    assert section["aligned_trials"] == 1 and not section["never_aligned"]
    t_align = section["per_trial"][0]["time_to_alignment_s"]
    assert 0.0 < t_align < 6.0
    after, same = section["after_alignment"]["team"], section["known_same_epochs"]["team"]
    assert after["epochs"] == same["epochs"] >= 10 * (scenario.protocol.duration - t_align) - 2
    assert after["rmse_pos"] < 0.2 and after["mean_nees"] < 7.81
    assert "known_same_epochs" in section and "Unknown initial frames" in report_text(metrics)
    assert "unknown_frames" not in build_metrics(scenario, [known], link, "scenario")


def test_a_trial_that_never_aligns_says_why(short_trial) -> None:
    scenario, record = short_trial
    blind = dataclasses.replace(
        record, events=[e for e in record.events if not isinstance(e, RobotObservation)]
    )
    link = LinkConfig.from_scenario(scenario.link)
    res = evaluate(blind, ("DCL",), link, initial_frames="unknown")
    section = build_metrics(scenario, [res], link, "scenario")["unknown_frames"]["DCL"]
    assert section["aligned_trials"] == 0 and section["after_alignment"] is None
    assert section["never_aligned"] == [{"trial": 3, "robot": 2, "why": "no mutual observation"}]
    assert "never aligned: no mutual observation" in report_text(
        build_metrics(scenario, [res], link, "scenario")
    )


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--initial-frames", "sideways"],
        ["node", "--robot", "1", "--md49", "loop://", "--initial-frames", "sideways"],
    ],
)
def test_a_bad_initial_frames_value_is_one_line_and_exit_2(argv, capsys, tmp_path) -> None:
    assert cli_main([*argv, *(["--out", str(tmp_path / "o")] if argv[0] == "run" else [])]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--initial-frames" in err and "'sideways'" in err, err
    assert not (tmp_path / "o").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_node_runs_its_own_frame_agent_with_unknown_frames() -> None:
    scenario = load_scenario("paper-experiment")
    spec = NodeSpec(scenario, robot=2, trial=3, md49="loop://", method="DCL",
                    initial_frames="unknown", listen=[f"tcp/127.0.0.1:{_free_port()}"])  # fmt: skip
    with NodeRuntime(spec) as rt:
        assert isinstance(rt.dcl, FramedDCL) and rt.dcl.reference == 1
        x, _ = rt.dcl.estimate(2)
        pose = scenario.trials[3].initial["robot2"]
        frame = own_frames(scenario, scenario.trial(3).seed)[2]
        np.testing.assert_allclose(x, in_frame(frame, np.array([pose.x, pose.y, pose.theta])))
        assert rt.estimate(0.0)["aligned"] is False
    with pytest.raises(ConfigError, match=r"^--method: 'DCL-LM' with --initial-frames unknown"):
        NodeRuntime(dataclasses.replace(spec, method="DCL-LM"))
    with NodeRuntime(dataclasses.replace(spec, initial_frames="known", method="DCL-LM")) as rt:
        assert "aligned" not in rt.estimate(0.0)  # the known node's output is unchanged
