"""One trial through the whole byte path: world → firmware mocks → wires → drivers → events.

`record_trial` runs the lockstep `Bench` with one `RobotNode` per robot attached to the bench's
ports exactly as it would be to real devices. Everything the estimators later consume is derived
from the bytes the drivers decoded: odometry from MD49/CAN counts, detections from RPLIDAR
scans. All methods of a trial then replay the same `TrialRecord`, so they are compared on
identical data.

Association needs a pose belief at the detection time. The observing node keeps its own
landmark-only filter (SL) — what robot 1 knows on its own, without any message — as the belief of
its `Perception` (`dcl_hil.estimator.perception`, the same class the real-time node runs with its
DCL agent as the belief). Initial poses are known, as in the paper (motion capture at t = 0); see
`dcl_hil.node_config.initial_beliefs`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.estimator import create
from dcl_hil.estimator.beacons import BeaconLink
from dcl_hil.estimator.events import Event
from dcl_hil.estimator.perception import Perception
from dcl_hil.link import InMemoryLink, LinkConfig, LinkHub
from dcl_hil.node import NodeOutput, RobotNode
from dcl_hil.node_config import (
    HOST_RATE_HZ,
    beacon_link,
    filter_config,
    initial_beliefs,
    observer_for,
    robot_ids,
    wheel_geometry,
)
from dcl_hil.samples import Scan
from dcl_hil.scenario import Scenario

if TYPE_CHECKING:  # the bench (PyBullet) loads only to record a trial; a robot's node never does
    from dcl_hil.emulator.bench import Bench


@dataclass
class TrialRecord:
    """Everything one trial produced on the host side, plus the ground truth."""

    scenario: Scenario
    trial: int
    seed: int
    events: list[Event]
    truth: dict[int, np.ndarray]  # robot → (K, 4) rows of t, x, y, θ at 10 Hz
    scans: dict[int, list[Scan]] = field(default_factory=dict)
    odometry: dict[int, list] = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)
    wire_bytes: dict[str, int] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return self.scenario.protocol.duration


class TeamPerception:
    """Every robot's `Perception`, their events collected for the methods; an observer's belief
    is its own landmark-only filter (SL). `consume` is called once per host-loop iteration and
    robot, in loop order.

    An observer of several robots gates its robot detections against the neighbours' pose
    beacons (`dcl_hil.estimator.beacons`), as the real-time node does: each robot broadcasts the
    belief it has on its own — its SL, or DR for a robot without a lidar — over an
    `InMemoryLink` with the scenario's link model (seeded by the trial), and an observer uses
    the latest beacon it heard from each neighbour, aged to the scan time."""

    def __init__(self, scenario: Scenario, trial: int) -> None:
        config = filter_config(scenario)
        initial = initial_beliefs(scenario, trial)
        self.robots: dict[int, Perception] = {}
        self._beliefs: dict = {}
        self.beacons: dict[int, BeaconLink] = {}
        observing = {rid: observer_for(scenario, rid) for rid in robot_ids(scenario).values()}
        several = any(o is not None and len(o[1].observed) > 1 for o in observing.values())
        if several:  # the beacons' link (the paper's pair needs none)
            hub = LinkHub(InMemoryLink(LinkConfig.from_scenario(scenario.link), seed=trial))
        for rid, observes in observing.items():
            if observes is None and not several:
                self.robots[rid] = Perception(rid)
                continue
            method = "SL" if observes is not None else "DR"
            belief = self._beliefs[rid] = create(method, {rid: initial[rid]}, 0.0, config)
            detector, observer = observes or (None, None)
            around = None
            if several:
                self.beacons[rid] = beacon_link(scenario, rid, hub.endpoint({rid}))
                around = self.beacons[rid].around
            self.robots[rid] = Perception(rid, belief, observer, detector, neighbours=around)
        self.events: list[Event] = []

    def consume(self, rid: int, out: NodeOutput, now: float) -> None:
        beacons = self.beacons.get(rid)
        if beacons is not None:
            beacons.deliver(now)  # hear the neighbours' beacons (nothing else is on this link)
        self.events.extend(self.robots[rid].step(out.odometry, out.scans, now))
        if beacons is not None and beacons.due(now):
            beacons.broadcast(*self._beliefs[rid].estimate(rid, now), now)

    def counts(self) -> Counter:
        out: Counter = Counter()
        for rid, perception in self.robots.items():
            if perception.observer is not None:
                out.update({f"robot{rid}_{k}": v for k, v in perception.observer.counts.items()})
        for rid, beacons in self.beacons.items():
            out.update({f"robot{rid}_beacons_{k}": v for k, v in beacons.counts.items()})
        return out


class Hosts:
    """The device side of every robot's host, hooked to the bench: drivers → samples.

    Every `HOST_RATE_HZ` the nodes exchange what is due and `sink(rid, out, now)` gets each
    node's new samples; the scans and odometry are also kept for the outputs (bag, TUM).
    """

    def __init__(
        self,
        bench: Bench,
        scenario: Scenario,
        trial: int,
        sink: Callable[[int, NodeOutput, float], None],
    ) -> None:
        self.ids = robot_ids(scenario)
        self.sink = sink
        self.nodes: dict[int, RobotNode] = {}
        for robot in scenario.robots:
            rid = self.ids[robot.name]
            ports = bench.ports[robot.name]
            md49 = MD49(
                ports["md49"], baudrate=robot.encoders.md49_baudrate, clock=lambda: bench.now
            )
            can = CanWheelEncoder(bench.can[robot.name]) if robot.name in bench.can else None
            lidar = None
            if robot.lidar is not None and "lidar" in ports:
                lidar = RPLidar(ports["lidar"], baudrate=robot.lidar.baudrate)
            self.nodes[rid] = RobotNode(
                rid,
                wheel_geometry(robot),
                md49=md49,
                can=can if robot.encoders.transport == "can" else None,
                lidar=lidar,
                command=lambda t, name=robot.name: scenario.trials[trial].command(name, t),
                lidar_mode=scenario.lidar.mode,
                poll_period=1.0 / robot.encoders.rate_hz,
            )
        self.scans: dict[int, list[Scan]] = {rid: [] for rid in self.nodes}
        self.odometry: dict[int, list] = {rid: [] for rid in self.nodes}
        self._next_host = 0.0
        started = bench.now  # one start time for all: a lidar's start request takes sim time
        for node in self.nodes.values():  # every board before any lidar (`start_lidar`)
            node.start_motors(started)
        for node in self.nodes.values():
            node.start_lidar()
        bench.add_host(self.hook)

    def hook(self, t: float) -> None:
        """Every bench step; the hosts run their loop at `HOST_RATE_HZ`, as a robot's would."""
        if t + 1e-9 < self._next_host:
            return
        self._next_host += 1.0 / HOST_RATE_HZ
        for rid, node in self.nodes.items():
            out = node.step(t)
            self.odometry[rid].extend(out.odometry)
            self.scans[rid].extend(out.scans)
            self.sink(rid, out, t)

    def counts(self) -> Counter:
        out: Counter = Counter()
        for rid, node in self.nodes.items():
            out.update({f"robot{rid}_{k}": v for k, v in node.counts.items()})
        return out

    def close(self) -> None:
        for node in self.nodes.values():
            node.close()


def truth_rows(bench: Bench, scenario: Scenario) -> dict[int, np.ndarray]:
    """robot id → (K, 4) rows of t, x, y, θ: the ground truth at 10 Hz so far."""
    ids = robot_ids(scenario)
    out = {}
    for robot in scenario.robots:
        track = bench.ground_truth.downsampled(robot.name, 10.0)
        out[ids[robot.name]] = np.column_stack([track.t, track.x, track.y, track.theta])
    return out


def wire_bytes(bench: Bench) -> dict[str, int]:
    return {
        f"{name}/{kind}": link.rx.bytes_sent
        for name, links in bench.links.items()
        for kind, link in links.items()
    }


def record_trial(scenario: Scenario, trial: int, seed: int | None = None) -> TrialRecord:
    """Run trial `trial` of `scenario` in lockstep and return what the hosts decoded."""
    from dcl_hil.emulator.bench import Bench

    with Bench(scenario, trial=trial, seed=seed) as bench:
        perception = TeamPerception(scenario, trial)
        hosts = Hosts(bench, scenario, trial, perception.consume)
        bench.run()
        truth, wire = truth_rows(bench, scenario), wire_bytes(bench)
        hosts.close()  # may take simulated time (the MD49's stop command)
        counts = hosts.counts()
        counts.update(perception.counts())
        events = sorted(perception.events, key=lambda e: e.t)
        return TrialRecord(
            scenario, trial, bench.seed, events, truth, hosts.scans, hosts.odometry, counts, wire
        )
