"""The node outside real time: link outage and recovery (lockstep), clock, late-join prediction."""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from dcl_hil import node_runtime
from dcl_hil.errors import ConfigError
from dcl_hil.estimator.dcl import DCLLM, settle
from dcl_hil.estimator.events import FilterConfig, RobotObservation
from dcl_hil.estimator.models import ProcessNoise
from dcl_hil.link import InMemoryLink, LinkConfig, LinkHub
from dcl_hil.node_runtime import NodeClock, NodeRuntime, NodeSpec, with_ports_file
from dcl_hil.scenario import load_scenario
from tests.estimator_sim import simulate

CFG = FilterConfig(
    noise=ProcessNoise(0.02**2, 0.05**2),
    gate=None,
    input_mode="interval",
    landmarks={10: (0.0, 5.0), 11: (4.0, -2.0)},
)
OUTAGE = (6.0, 10.0)
DT, STEPS = 0.125, 160  # 20 s


def _owner(ev) -> int:
    return ev.observer if isinstance(ev, RobotObservation) else ev.robot


def test_a_node_survives_a_link_outage_and_recovers() -> None:
    """Robot 1 (landmarks, observes robot 2 every other step) and robot 2 each run their own
    DCL-LM, joined only by `LinkHub` endpoints on an `InMemoryLink` with a 4 s blackout."""
    sim = simulate(
        np.random.default_rng(5), 2, STEPS, DT, CFG,
        lambda k: [(1, 2)] if k % 2 == 0 else [], landmark_robots=(1,),
    )  # fmt: skip
    link = InMemoryLink(LinkConfig(latency_s=0.01, outages=(OUTAGE,)))
    hub = LinkHub(link)
    nodes = {
        r: DCLLM({r: sim.initial[r]}, 0.0, CFG, link=hub.endpoint({r}), local={r}) for r in (1, 2)
    }
    fused_at, trace2_at, observed = {}, {}, {"during": 0}
    marks = iter((OUTAGE[0], OUTAGE[1] + 1.0, sim.times[-1] + 1.0))
    mark = next(marks)
    for ev in sim.events:
        while ev.t > mark:
            fused_at[mark] = nodes[1].accounting.counts["robot"]["fused"]
            trace2_at[mark] = float(np.trace(nodes[2].estimate(2)[1][:2, :2]))
            mark = next(marks, np.inf)
        observed["during"] += isinstance(ev, RobotObservation) and OUTAGE[0] <= ev.t < OUTAGE[1]
        nodes[_owner(ev)].process(ev)
        settle(nodes.values(), ev.t, hub.next_arrival)
    settle(nodes.values(), sim.events[-1].t + 2.0, hub.next_arrival)
    fused_at[mark] = nodes[1].accounting.counts["robot"]["fused"]
    trace2_at[mark] = float(np.trace(nodes[2].estimate(2)[1][:2, :2]))
    before, after_outage, end = sorted(fused_at)

    # exchanges before the outage, none completed for observations inside it, and they resume
    assert fused_at[before] >= 10
    assert fused_at[after_outage] - fused_at[before] <= 1  # one may straddle the start
    assert fused_at[end] - fused_at[after_outage] >= 20
    # the observer's notices went out once per reply timeout (it refuses new exchanges while
    # one is open) and were all dropped for the outage; nothing else was lost
    counts = nodes[1].accounting.counts["robot"]
    total = link.stats.total()
    span = OUTAGE[1] - OUTAGE[0]
    assert span / nodes[1].reply_timeout - 1 <= total.dropped_msgs["outage"] <= observed["during"]
    assert sum(total.dropped_msgs.values()) == total.dropped_msgs["outage"]
    assert total.in_flight_msgs == 0
    assert counts["lost"] == nodes[1].comm["timeouts"] >= total.dropped_msgs["outage"] - 1
    assert counts["lost"] + counts["busy"] >= observed["during"] - 1
    # robot 2 (odometry only) drifts during the blackout and is pulled back after it
    assert trace2_at[after_outage] > 2.0 * trace2_at[before]
    assert trace2_at[end] < 0.5 * trace2_at[after_outage]
    # each agent counts the exchanges it took part in: robot 2 those it answered and took the
    # reply of, robot 1 those it completed (the replies lost in the outage it never took)
    assert nodes[1].agents[1].exchanges == nodes[1].comm["exchanges"] == fused_at[end]
    assert fused_at[end] - 2 <= nodes[2].agents[2].exchanges <= nodes[1].agents[1].exchanges
    assert nodes[2].comm["exchanges"] == 0  # the team's figure stays the observer's count
    x2, P2 = nodes[2].estimate(2)
    err = x2[:2] - sim.truth[2][-1][:2]
    assert float(err @ np.linalg.solve(P2[:2, :2], err)) < 13.8  # χ²(2) at 99.9 %
    assert np.all(np.linalg.eigvalsh(P2) > 0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_late_node_is_predicted_along_the_commanded_profile_to_its_first_baseline() -> None:
    scenario = load_scenario("paper-experiment")
    spec = NodeSpec(
        scenario, robot=2, trial=3, md49="loop://", listen=[f"tcp/127.0.0.1:{_free_port()}"]
    )
    with NodeRuntime(spec) as rt:
        segments = scenario.trials[3].motion["robot2"]
        until = segments[0].duration + 0.4  # inside the second segment
        inputs = rt._profile_inputs(until)
        assert [e.t for e in inputs] == pytest.approx([segments[0].duration, until])
        assert [(e.v, e.w) for e in inputs] == [(s.v, s.w) for s in segments[:2]]
        for event in inputs:
            rt.dcl.process(event)
        x, P = rt.dcl.estimate(2)
    # the unicycle along the profile from the known initial pose
    pose = scenario.trials[3].initial["robot2"]
    th, px, py = pose.theta, pose.x, pose.y
    for dt, seg in ((segments[0].duration, segments[0]), (0.4, segments[1])):
        for _ in range(1000):
            px += seg.v * np.cos(th) * dt / 1000
            py += seg.v * np.sin(th) * dt / 1000
            th += seg.w * dt / 1000
    np.testing.assert_allclose(x, [px, py, th], atol=0.01)  # one model step per segment
    assert P[0, 0] > 0.01**2  # the prediction grew the prior
    # past the profile's end the robot stands still
    total = sum(s.duration for s in segments)
    assert rt._profile_inputs(total + 1.0)[-1].v == 0.0


def test_node_clock_and_config_errors() -> None:
    clock = NodeClock(epoch=0.0)
    assert clock() > 0 and NodeClock()() < 1.0
    with pytest.raises(ConfigError, match="--clock"):
        NodeClock(source="gps")
    scenario = load_scenario("paper-experiment")
    with pytest.raises(ConfigError, match="--method"):
        NodeRuntime(NodeSpec(scenario, robot=1, md49="loop://", method="CCL"))
    with pytest.raises(ConfigError, match="--md49/--can"):
        NodeRuntime(NodeSpec(scenario, robot=1))
    with pytest.raises(ConfigError, match=r"link\.preset"):
        NodeRuntime(NodeSpec(scenario, robot=1, md49="loop://", impairment="carrier-pigeon"))


def test_the_ports_file_gives_each_robot_its_devices_and_the_team_epoch(
    tmp_path, monkeypatch
) -> None:
    """What `dcl-hil node --ports-file` reads from the file `dcl-hil emulate` writes."""
    scenario = load_scenario("paper-experiment")
    served = {
        "robot1": {
            "lidar": {"pty": "/dev/pts/7", "rfc2217": "rfc2217://127.0.0.1:5001"},
            "md49": {"pty": "/dev/pts/8", "rfc2217": "rfc2217://127.0.0.1:5002"},
        },
        "robot2": {
            "md49": {"pty": "/dev/pts/9", "rfc2217": "rfc2217://127.0.0.1:5003"},
            "can": {"slcan": "/dev/pts/10"},
        },
    }
    path = tmp_path / "ports.json"
    path.write_text(json.dumps(served))
    written = time.monotonic()
    one = with_ports_file(NodeSpec(scenario, robot=1), path)
    assert (one.lidar, one.md49, one.can) == (
        "rfc2217://127.0.0.1:5001", "rfc2217://127.0.0.1:5002", None,
    )  # fmt: skip
    assert abs(one.epoch - written) < 1.0  # the file's time on CLOCK_MONOTONIC
    two = with_ports_file(NodeSpec(scenario, robot=2, epoch=12.5), path)
    assert (two.lidar, two.md49, two.can, two.epoch) == (None, None, "slcan:/dev/pts/10", 12.5)
    # an explicit encoder source replaces the file's, and an explicit lidar wins
    mine = with_ports_file(NodeSpec(scenario, robot=1, lidar="/dev/ttyUSB0", can="virtual:x"), path)
    assert (mine.lidar, mine.md49, mine.can) == ("/dev/ttyUSB0", None, "virtual:x")
    with pytest.raises(ConfigError, match="--robot"):
        with_ports_file(NodeSpec(scenario, robot=3), path)
    path.write_text(json.dumps({"robot1": served["robot1"]}))
    with pytest.raises(ConfigError, match=r"--ports-file.*robot2"):
        with_ports_file(NodeSpec(scenario, robot=2), path)
    monkeypatch.setattr(node_runtime, "PORTS_FILE_WAIT_S", 0.2)
    with pytest.raises(ConfigError, match="--ports-file"):
        with_ports_file(NodeSpec(scenario, robot=1), tmp_path / "missing.json")


def test_the_readme_node_recipe_has_nothing_to_fill_in() -> None:
    """Copy-pasteable: every placeholder is gone, and the commands parse as the CLI takes them
    (tests/test_node_realtime.py runs them)."""
    from dcl_hil.cli import build_parser
    from tests.test_node_realtime import readme_recipe

    emulate, *nodes = readme_recipe()
    assert len(nodes) == 2
    parser = build_parser()
    ports = parser.parse_args(emulate).ports_file
    for k, args in enumerate(nodes, 1):
        assert not any(a.startswith("$") or "/dev/pts" in a for a in args), args
        parsed = parser.parse_args(args)
        assert parsed.robot == k and parsed.ports_file == ports
        assert (parsed.lidar, parsed.md49, parsed.can, parsed.epoch) == (None,) * 4


def test_team_nodes_tell_neighbours_apart_by_the_beacons_on_their_link() -> None:
    """Two `NodeRuntime`s of a team of 3 on one epoch, joined by their Zenoh link: robot 2's node
    sends its pose beacon (through `_consume`, as its loop does), robot 1's DCL agent polls the
    link and never sees it, and robot 1's observer attributes a detection to robot 2 by it —
    robot 3, never heard from, is no candidate."""
    from dcl_hil.estimator.beacons import BEACON_PERIOD_S
    from dcl_hil.estimator.frontend.detection import ScanDetections
    from dcl_hil.estimator.messages import StateBroadcast
    from dcl_hil.node import NodeOutput
    from tests.test_team import _detection

    scenario = load_scenario("team", robots=3)
    ports = {r: _free_port() for r in (1, 2)}
    epoch = time.monotonic()
    loop = {"md49": "loop://", "lidar": "loop://", "epoch": epoch}
    connect = {1: [], 2: [f"tcp/127.0.0.1:{ports[1]}"]}
    specs = [
        NodeSpec(
            scenario, robot=r, listen=[f"tcp/127.0.0.1:{ports[r]}"], connect=connect[r], **loop
        )
        for r in (1, 2)
    ]
    with NodeRuntime(specs[0]) as one, NodeRuntime(specs[1]) as two:
        assert one.beacons.listeners == (2, 3) and two.beacons.listeners == (1, 3)
        assert one.perception.neighbours == one.beacons.around  # the lockstep runner's path
        deadline = time.monotonic() + 10.0
        while 2 not in one.beacons.latest and time.monotonic() < deadline:
            two._consume(NodeOutput(), two.clock())  # sends when one period has passed
            one.dcl.poll(one.clock())
            time.sleep(0.02)
        sent = two.beacons.counts["sent"]
        assert sent >= 2 and sent % 2 == 0  # one copy per listener, at most every period
        assert two.link.stats.total().offered_bytes == sent * StateBroadcast.size()
        assert two.estimate(two.clock())["beacons"]["sent"] == sent
        assert one.dcl.comm["ignored"] == 0 and one.dcl.comm["messages"] == 0
        t = one.clock()
        around = one.perception.neighbours(t)
        assert set(around) == {2}
        x2, P2 = around[2]
        np.testing.assert_allclose(x2, initial_pose(scenario, 2), atol=1e-9)  # it stands still
        age = t - one.beacons.latest[2].t  # constant position, widened for the age
        assert 0 <= age < BEACON_PERIOD_S + 5.0
        heard = one.beacons.latest[2]
        assert P2[0, 0] == pytest.approx(heard.P[0] + (one.beacons.speed * age) ** 2, rel=1e-9)
        assert P2[2, 2] == pytest.approx(heard.P[8] + (one.beacons.turn * age) ** 2, rel=1e-9)
        x1, P1 = one.dcl.estimate(1, t)
        d = x2[:2] - x1[:2]
        c, s = np.cos(x1[2]), np.sin(x1[2])
        found = ScanDetections(t, (_detection(t, c * d[0] + s * d[1], -s * d[0] + c * d[1]),))
        events = one.perception.observer.events(found, x1, P1, around)
        assert [(e.observer, e.observed) for e in events] == [(1, 2)]


def initial_pose(scenario, robot: int) -> np.ndarray:
    pose = scenario.trials[0].initial[f"robot{robot}"]
    return np.array([pose.x, pose.y, pose.theta])
