"""The `team` scenario: N robots, each with a lidar and a target, through the whole byte path.

What must hold: the template expands and validates for every N in 2..16 and refuses others in one
line (exit 2); the patrol circles keep clear of pillars, landmarks, walls and each other for any
seed; a short run of a small team (recorded once for the module) gives every robot finite
estimates with DCL exchanging with several neighbours, on executed paths that touch nothing and
never back up at the start, with every robot's pose beacons heard by its observers; and a robot
detection is attributed to the neighbour whose predicted position it matches, not to "the"
observed robot.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from dcl_hil._scenario_placement import half_extents
from dcl_hil._scenario_team import expand_team
from dcl_hil._scenario_yaml import read_yaml
from dcl_hil.errors import ConfigError
from dcl_hil.estimator.beacons import BEACON_PERIOD_S
from dcl_hil.estimator.events import RobotObservation
from dcl_hil.estimator.frontend.detection import Detection, DetectionStatus, ScanDetections
from dcl_hil.estimator.frontend.observer import Observer
from dcl_hil.estimator.messages import StateBroadcast
from dcl_hil.estimator.models import wrap_array
from dcl_hil.node_config import observer_for
from dcl_hil.scenario import SCENARIO_DIR, load_scenario, parse_scenario

TEMPLATE = read_yaml(SCENARIO_DIR / "team.yaml")
# the short run: trial 9 of a team of 3 for 30 steps (5 s), in which robot 1 sees both others
# and they see it (its circles start in sight of each other)
TRIAL, STEPS = 9, 30


@pytest.mark.parametrize("n", range(2, 17))
def test_team_loads_for_every_size(n: int) -> None:
    s = load_scenario("team", robots=n)
    assert s.name == f"team-{n}" and len(s.robots) == n
    assert all(r.lidar is not None and r.target is not None for r in s.robots)
    assert {r.encoders.transport for r in s.robots} == ({"md49", "can"} if n >= 3 else {"md49"})
    assert len(s.room.obstacles) == n and len(s.landmarks) == 2 * n
    for rid in (1, n):  # every robot observes every other one
        _, observer = observer_for(s, rid)
        assert observer.observed == tuple(j for j in range(1, n + 1) if j != rid)


@pytest.mark.parametrize("bad", [1, 17, 0, -3])
def test_team_size_outside_2_to_16_is_refused(bad: int) -> None:
    with pytest.raises(ConfigError, match="--robots") as err:
        load_scenario("team", robots=bad)
    assert "2..16" in str(err.value)
    with pytest.raises(ConfigError, match="--robots"):
        load_scenario("paper-experiment", robots=3)  # a scenario that lists its robots


def test_cli_bad_team_size_is_one_line_exit_2(tmp_path, capsys) -> None:
    from dcl_hil.cli import main

    assert main(["run", "team", "--robots", "17", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--robots" in err, err
    assert not (tmp_path / "o").exists()


def _circles(trial, names):
    """(centre, radius) of each robot's patrol from its start pose and segments."""
    out = {}
    for name in names:
        pose, segments = trial.initial[name], trial.motion[name]
        radii = [abs(s.v / s.w) for s in segments]
        assert max(radii) - min(radii) < 0.02, (name, radii)  # every segment: the same circle
        r = abs(segments[0].v / segments[0].w)
        side = math.copysign(1.0, segments[0].w)  # centre to the left when turning left
        centre = np.array(
            [pose.x - side * r * math.sin(pose.theta), pose.y + side * r * math.cos(pose.theta)]
        )
        out[name] = (centre, r)
    return out


@pytest.mark.parametrize("n, seed", [(2, 1), (5, 7), (10, 123), (16, 99)])
def test_patrol_circles_keep_clear_for_any_seed(n: int, seed: int) -> None:
    data = copy.deepcopy(TEMPLATE)
    data["protocol"]["seed"] = seed
    s = parse_scenario(expand_team(data, n))
    reach = max(math.hypot(*half_extents(r)) for r in s.robots)
    for trial in s.trials:
        circles = _circles(trial, [r.name for r in s.robots])
        for name, (c, r) in circles.items():
            assert r - reach > s.room.obstacles[0].size_x / math.sqrt(2), name
            walls = min(c[0], c[1], s.room.width - c[0], s.room.length - c[1])
            assert walls - r - reach > 0.2, name
            for lm in s.landmarks:
                assert math.hypot(*(c - (lm.x, lm.y))) - r - reach - lm.diameter / 2 > 0.1
            for other, (c2, r2) in circles.items():
                if other != name:
                    assert math.hypot(*(c - c2)) - r - r2 - 2 * reach > 0.4, (name, other)


def _detection(t: float, x: float, y: float) -> Detection:
    R = np.diag([0.02**2, math.radians(2.0) ** 2])
    rng, bearing = math.hypot(x, y), math.atan2(y, x)
    centre = np.array([x, y])
    return Detection(
        t, rng, bearing, R, centre, np.eye(2) * 1e-4, "robot", 0.06, DetectionStatus.OK, 20, 0.003
    )


def test_association_tells_neighbours_apart() -> None:
    observer = Observer(1, [2, 3, 4], {}, gate=9.21)
    me, P = np.array([0.0, 0.0, math.pi / 2]), np.diag([1e-3, 1e-3, 1e-4])
    small = np.diag([2e-3, 2e-3, 1e-3])
    neighbours = {2: (np.array([2.0, 0.0, 0.0]), small), 3: (np.array([0.0, 3.0, 0.0]), small)}
    # robot 2 lies on the observer's right (x = 2 in the map = bearing −90°), robot 3 ahead
    found = ScanDetections(1.0, (_detection(1.0, 0.0, -2.02), _detection(1.0, 2.99, 0.0)))
    events = observer.events(found, me, P, neighbours)
    seen = {e.observed: e for e in events if isinstance(e, RobotObservation)}
    assert set(seen) == {2, 3}  # robot 4 has no prediction: never a candidate
    assert seen[2].range == pytest.approx(2.02) and seen[3].range == pytest.approx(2.99)
    # two neighbours side by side within each other's gate: the detection is ambiguous, dropped
    close = {2: (np.array([2.0, 0.05, 0.0]), small), 3: (np.array([2.0, -0.05, 0.0]), small)}
    found = ScanDetections(2.0, (_detection(2.0, 0.0, -2.0),))
    assert observer.events(found, me, P, close) == []
    assert observer.counts["robot_ambiguous"] == 1
    # far from every prediction: gated out, not forced onto a robot
    found = ScanDetections(3.0, (_detection(3.0, -1.5, -1.5),))
    assert observer.events(found, me, P, neighbours) == []
    assert observer.counts["robot_gated_out"] == 1


@pytest.fixture(scope="module")
def short_run():
    """`TRIAL` of a team of 3 for `STEPS` steps through the byte path, recorded once: the one
    run every test below reads."""
    from dcl_hil.experiment.pipeline import run_trial
    from dcl_hil.link import LinkConfig

    s = load_scenario("team", robots=3)
    s = dataclasses.replace(s, protocol=dataclasses.replace(s.protocol, steps=STEPS))
    link = LinkConfig.from_scenario(s.link)
    return s, run_trial(s, TRIAL, ["DCL", "CCL", "SL"], link, parallel=False)


def test_short_team_run_through_the_byte_path(short_run) -> None:
    _, result = short_run
    record = result.record
    pairs = {(e.observer, e.observed) for e in record.events if isinstance(e, RobotObservation)}
    assert {(1, 2), (2, 1)} <= pairs and len(pairs) >= 3, pairs  # both ways, several robots
    assert any(len({j for o, j in pairs if o == i}) >= 2 for i in (1, 2, 3)), pairs
    for name, run in result.runs.items():
        for rid, (x, P) in run.estimates.items():
            assert np.isfinite(x).all() and np.isfinite(P).all(), (name, rid)
    dcl = result.runs["DCL"]
    assert dcl.accounting["robot"]["fused"] >= 3
    assert dcl.comm["messages"] > 0 and dcl.comm["bytes"] > 0


def test_executed_team_paths_touch_nothing(short_run) -> None:
    """Pillars, landmarks, walls, other robots — and no robot backs away from its start (the
    autopilot used to drive a board in signed mode with unsigned bytes: full reverse)."""
    s, result = short_run
    truth = result.truth()
    reach = math.hypot(0.36, 0.24) / 2
    for rid, pose in truth.items():
        x, y = pose[:, 0], pose[:, 1]
        assert min(x.min(), y.min(), s.room.width - x.max(), s.room.length - y.max()) > reach
        for b in s.room.obstacles:
            d = np.hypot(
                np.maximum(abs(x - b.x) - b.size_x / 2, 0),
                np.maximum(abs(y - b.y) - b.size_y / 2, 0),
            )
            assert d.min() > reach + 0.02, rid
        for lm in s.landmarks:
            assert np.hypot(x - lm.x, y - lm.y).min() > reach + lm.diameter / 2 + 0.02, rid
        for other, pose2 in truth.items():
            if other != rid:
                assert np.hypot(*(pose[:, :2] - pose2[:, :2]).T).min() > 2 * reach + 0.05
        start, rows = s.trials[TRIAL].initial[f"robot{rid}"], result.record.truth[rid]
        early = rows[:, 0] <= 1.0  # the first second: each board in signed mode from its start
        heading = np.array([math.cos(start.theta), math.sin(start.theta)])
        along = (rows[early, 1:3] - (start.x, start.y)) @ heading
        assert along.min() > -0.005, (rid, along.min())  # never reversing


def test_the_observers_tell_neighbours_apart_by_their_beacons(short_run) -> None:
    """Each robot broadcast its pose over the scenario's link model and each observer heard
    both neighbours; robot detections were attributed with those beacons."""
    s, result = short_run
    counts = result.record.counts
    duration = STEPS * s.protocol.step
    for rid in (1, 2, 3):
        sent = counts[f"robot{rid}_beacons_sent"]
        # two listeners, one beacon per BEACON_PERIOD_S: bounded bytes
        assert 2 * duration / BEACON_PERIOD_S * 0.8 < sent <= 2 * duration / BEACON_PERIOD_S + 2
        assert counts[f"robot{rid}_beacons_bytes_sent"] == sent * StateBroadcast.size()
        assert counts[f"robot{rid}_beacons_heard"] >= 0.8 * sent  # 5 % loss and bursts
    attributed = sum(counts[f"robot{rid}_robot"] for rid in (1, 2, 3))
    assert attributed >= 3 and attributed == sum(
        isinstance(e, RobotObservation) for e in result.record.events
    )


def test_beacons_keep_the_newest_count_bad_ones_and_pass_the_rest_on() -> None:
    from dcl_hil.estimator.beacons import BeaconLink
    from dcl_hil.estimator.messages import ObservationNotice
    from dcl_hil.link import InMemoryLink, LinkHub

    hub = LinkHub(InMemoryLink("perfect"))
    one, two = (BeaconLink(hub.endpoint({r}), r, {1, 2}, 0.3, 0.5) for r in (1, 2))
    assert one.listeners == (2,) and one.due(0.0)
    x, P = np.array([1.0, 2.0, 0.5]), np.diag([1e-3, 2e-3, 3e-4])
    two.broadcast(x, P, 1.0)
    assert not two.due(1.0 + BEACON_PERIOD_S / 2) and two.due(1.0 + BEACON_PERIOD_S)
    two.broadcast(x + 0.1, P, 2.0)
    notice = ObservationNotice(2, 1, 7, 2_000_000_000).to_bytes()
    two.send(2, 1, notice, 2.0)  # an agent's message: passed on untouched
    two.send(2, 1, StateBroadcast(2, 0xFFFF, 9, 0).to_bytes()[:-8], 2.0)  # a truncated beacon
    assert [d[3] for d in one.deliver(2.5)] == [notice]
    assert one.counts == {"heard": 2, "bad": 1}
    old = StateBroadcast(2, 0xFFFF, 0, 500_000_000, x=(9.0, 9.0, 0.0), P=(0.0,) * 9)
    two.send(2, 1, old.to_bytes(), 2.5)  # older than the one held: kept out
    assert one.deliver(3.0) == [] and one.counts["stale"] == 1
    (xj, Pj), age = one.around(3.0)[2], 1.0
    np.testing.assert_allclose(xj, x + 0.1)
    np.testing.assert_allclose(np.diag(Pj), np.diag(P) + np.array([0.3, 0.3, 0.5]) ** 2 * age**2)


def test_no_robot_moves_while_the_hosts_start() -> None:
    """Each lidar start blocks about 0.16 s of simulated time on the device's answers; a board
    its host has not taken yet keeps driving the profile, and no encoder sample records that.
    Every host takes its board before any lidar starts, so the robots stay where every filter
    begins (ten robots: the last used to have driven 0.3 m and 20° before its first sample)."""
    from dcl_hil.emulator.bench import Bench
    from dcl_hil.experiment.trial import Hosts

    s = load_scenario("team", robots=10)
    with Bench(s, trial=TRIAL) as bench:
        hosts = Hosts(bench, s, TRIAL, lambda *_: None)
        assert bench.now > 1.0  # the ten lidar starts took simulated time
        for name, start in s.trials[TRIAL].initial.items():
            track = bench.ground_truth.track(name)
            moved = np.hypot(track.x - start.x, track.y - start.y).max()
            turned = np.abs(wrap_array(track.theta - start.theta)).max()
            assert moved < 0.005 and turned < 0.005, (name, moved, turned)
        hosts.close()
