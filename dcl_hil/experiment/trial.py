"""One trial through the whole byte path: world → firmware mocks → wires → drivers → events.

`record_trial` runs the lockstep `Bench` with one `RobotNode` per robot attached to the bench's
ports exactly as it would be to real devices. Everything the estimators later consume is derived
from the bytes the drivers decoded: odometry from MD49/CAN counts, detections from RPLIDAR
scans. All methods of a trial then replay the same `TrialRecord`, so they are compared on
identical data.

Association needs a pose belief at the detection time. The observing node keeps its own
landmark-only filter (SL) — what robot 1 knows on its own, without any message — fed its
odometry and landmark fixes in stamp order through a reorder buffer (`REORDER_DELAY`), and
predicted to each scan's detection time before the scan's detections are gated. Initial poses are
known, as in the paper (motion capture at t = 0); see `initial_beliefs`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.emg49 import Emg49Geometry
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.estimator import create
from dcl_hil.estimator.events import Event, FilterConfig
from dcl_hil.estimator.frontend import CylinderClass, CylinderDetector, FrontEndConfig
from dcl_hil.node import NodeOutput, Observer, ReorderBuffer, RobotNode, odometry_event
from dcl_hil.samples import Scan
from dcl_hil.scenario import Scenario

if TYPE_CHECKING:  # the bench (PyBullet) loads only to record a trial; a robot's node never does
    from dcl_hil.emulator.bench import Bench

ROBOT_CLASS = "robot"
HOST_RATE_HZ = 100.0  # how often each node's loop services its ports (a driver spin rate)
# The node's own filter takes its samples in stamp order once every source has passed them: an
# encoder sample latched inside a scan arrives after that scan's detections.
REORDER_DELAY = 0.3
LANDMARK_CLASS = "landmark"


def robot_ids(scenario: Scenario) -> dict[str, int]:
    """Scenario robot names → the integer ids the estimators use (1, 2, … in file order)."""
    return {robot.name: k + 1 for k, robot in enumerate(scenario.robots)}


def wheel_geometry(robot) -> Emg49Geometry:
    """The nominal drive geometry a robot's host uses (the world runs the true sizes)."""
    return Emg49Geometry(
        track_width=robot.wheels.track,
        counts_per_rev=robot.encoders.counts_per_rev,
        wheel_diameter=robot.wheels.diameter,
    )


def landmark_map(scenario: Scenario) -> dict[int, tuple[float, float]]:
    return {lm.id: (lm.x, lm.y) for lm in scenario.landmarks}


def filter_config(scenario: Scenario) -> FilterConfig:
    """The estimator settings every method of a run shares: encoder odometry, the map."""
    return FilterConfig(input_mode="interval", landmarks=landmark_map(scenario))


def initial_beliefs(
    scenario: Scenario, trial: int, sigma_xy: float = 0.01, sigma_theta: float = 0.01
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Known initial poses (the paper's motion capture), with a small prior covariance."""
    ids = robot_ids(scenario)
    P0 = np.diag([sigma_xy**2, sigma_xy**2, sigma_theta**2])
    out = {}
    for name, pose in scenario.trials[trial].initial.items():
        out[ids[name]] = (np.array([pose.x, pose.y, pose.theta]), P0.copy())
    return out


def landmark_classes(scenario: Scenario) -> dict[int, str]:
    """Landmark id → the front-end class of its radius (see `front_end`)."""
    radii = sorted({lm.diameter / 2 for lm in scenario.landmarks})
    name = {r: LANDMARK_CLASS if i == 0 else f"{LANDMARK_CLASS}{i}" for i, r in enumerate(radii)}
    return {lm.id: name[lm.diameter / 2] for lm in scenario.landmarks}


def front_end(scenario: Scenario, mount) -> FrontEndConfig:
    """Cylinder classes from the scenario: robot 2's target and the landmark cylinders."""
    classes = []
    for robot in scenario.robots:
        if robot.target is not None:
            classes.append(CylinderClass(ROBOT_CLASS, robot.target.diameter / 2))
            break
    names = landmark_classes(scenario)
    radii = {names[lm.id]: lm.diameter / 2 for lm in scenario.landmarks}
    classes += [CylinderClass(name, r) for name, r in sorted(radii.items())]
    return FrontEndConfig(
        cylinders=tuple(classes),
        range_min=scenario.lidar.min_range,
        range_max=scenario.lidar.max_range,
        sigma_r=scenario.lidar.range_sigma,
        mount=(mount.x, mount.y, mount.yaw),
    )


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


class Perception:
    """What the robots' hosts make of their samples: front end, association, the observer's own
    filter. `consume` is called once per host-loop iteration and robot, in loop order."""

    def __init__(self, scenario: Scenario, trial: int) -> None:
        self.ids = robot_ids(scenario)
        self.detectors: dict[int, CylinderDetector] = {}
        self.observers: dict[int, Observer] = {}
        self.local: dict[int, object] = {}
        config = filter_config(scenario)
        initial = initial_beliefs(scenario, trial)
        target_robot = next(
            (self.ids[r.name] for r in scenario.robots if r.target is not None), None
        )
        for robot in scenario.robots:
            rid = self.ids[robot.name]
            if robot.lidar is None:
                continue
            self.detectors[rid] = CylinderDetector(front_end(scenario, robot.lidar))
            if target_robot is not None and target_robot != rid:
                self.observers[rid] = Observer(
                    rid, target_robot, config.landmarks, landmark_classes=landmark_classes(scenario)
                )
                self.local[rid] = create("SL", {rid: initial[rid]}, 0.0, config)
        self.events: list[Event] = []
        self._ordered = {rid: ReorderBuffer(REORDER_DELAY) for rid in self.local}

    def consume(self, rid: int, out: NodeOutput, now: float) -> None:
        for odo in out.odometry:
            event = odometry_event(rid, odo)
            self.events.append(event)
            if rid in self.local:
                self._ordered[rid].push([event])
        if rid not in self.observers:
            return
        local = self.local[rid]
        for scan in out.scans:
            found = self.detectors[rid].detect(scan)
            t_det = min((d.t for d in found.detections), default=found.stamp)
            x, P = local.estimate(rid, t_det)
            observations = self.observers[rid].events(found, x, P)
            self.events.extend(observations)
            self._ordered[rid].push(observations)
        for event in self._ordered[rid].release(now):
            local.process(event)

    def counts(self) -> Counter:
        out: Counter = Counter()
        for rid, observer in self.observers.items():
            out.update({f"robot{rid}_{k}": v for k, v in observer.counts.items()})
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
        for node in self.nodes.values():
            node.start(started)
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
        perception = Perception(scenario, trial)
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
