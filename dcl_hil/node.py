"""The program that runs on each robot: devices through drivers, samples, detections, events.

A `RobotNode` owns one robot's drivers (an `RPLidar` if it carries one, and its wheel encoders
through an `MD49` board or a `CanWheelEncoder`), turns their bytes into timestamped samples
(`Scan`, `WheelTicks` → `Odometry`), runs the LiDAR front end on every scan, and commands its
motors through the MD49 as a robot's controller would, following a velocity profile. It never
reads the wall clock itself: `step(t)` is called with the host time, by the lockstep bench or
by the real-time loop of `dcl-hil node`. Only the URLs (or port objects) differ between the
bench and a robot. A velocity command that gives a non-finite wheel speed (NaN, ±inf) stops both
motors and is counted (`counts["bad_commands"]`): skipping it would leave the board at its last
speed until its 2 s serial timeout.

`Observer` turns detections into estimator events. Detections are classified against the known
static landmarks first (Mahalanobis gate on the predicted landmark position from the node's own
pose estimate), and a detection of the robot-cylinder class that matches no landmark is robot 2
— the paper's convention (one dynamic landmark) — unless it lies within `landmark_exclusion` of a
mapped landmark (a mis-fitted partial view of that landmark). More than one candidate in a scan
is ambiguous and dropped (counted).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from dcl_hil.drivers.encoder import md49_protocol
from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.emg49 import Emg49Geometry, Odometer
from dcl_hil.drivers.encoder.errors import EncoderUsageError
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.estimator.events import LandmarkObservation, OdometryInput, RobotObservation
from dcl_hil.estimator.frontend import CylinderDetector, ScanDetections, Target, associate
from dcl_hil.estimator.models import landmark_model
from dcl_hil.samples import Odometry, Scan

VelocityCommand = Callable[[float], tuple[float, float]]


@dataclass
class NodeOutput:
    """What one `step` produced."""

    odometry: list[Odometry] = field(default_factory=list)
    scans: list[Scan] = field(default_factory=list)
    detections: list[ScanDetections] = field(default_factory=list)


class RobotNode:
    """One robot's host side. `robot` is the integer id the estimators use.

    The wheel counts come from the CAN tick node when `can` is given, else from the MD49's GET
    ENCODERS polls; the MD49, when given, always takes the speed commands.
    """

    def __init__(
        self,
        robot: int,
        geometry: Emg49Geometry,
        *,
        md49: MD49 | None = None,
        can: CanWheelEncoder | None = None,
        lidar: RPLidar | None = None,
        detector: CylinderDetector | None = None,
        command: VelocityCommand | None = None,
        lidar_mode: str | int | None = None,
        poll_period: float = 1.0 / 6.0,
        command_period: float = 0.05,
    ) -> None:
        if md49 is None and can is None:
            raise ValueError("a node needs its wheel encoders: give md49= or can=")
        if command is not None and md49 is None:
            raise ValueError("commanding the motors needs the MD49 board (md49=)")
        self.robot, self.geometry = robot, geometry
        self.md49, self.can, self.lidar = md49, can, lidar
        self.detector = detector if lidar is not None else None
        self.command, self.lidar_mode = command, lidar_mode
        self.poll_period, self.command_period = poll_period, command_period
        self.odometer = Odometer(geometry)
        self._next_poll = 0.0
        self._next_command = 0.0
        self.counts: Counter[str] = Counter()

    def start(self, t: float) -> None:
        """Configure the devices without waiting: MD49 signed mode, lidar scan request."""
        if self.md49 is not None:
            self.md49.set_mode(1)  # signed speeds, motor 1 = left, motor 2 = right
            self._next_poll = t
        if self.lidar is not None:
            self.lidar.start_scan(self.lidar_mode, check_health=False, wait=False)
        self._next_command = t

    def step(self, t: float) -> NodeOutput:
        """Exchange what is due at host time `t` and return the new samples."""
        out = NodeOutput()
        if self.md49 is not None:
            self._drive(t)
        if self.can is None:  # the MD49 is the encoder source unless a CAN tick node is
            ticks = self.md49.collect()
            if ticks is not None:
                self._odometry(ticks, out)
            if t >= self._next_poll and self.md49.reader.pending is None:
                self.md49.start_read_encoders()
                behind = max(1, math.ceil((t - self._next_poll) / self.poll_period))
                self._next_poll += behind * self.poll_period
        if self.can is not None:
            for ticks in self.can.poll():
                self._odometry(ticks, out)
        if self.lidar is not None:
            for scan in self.lidar.poll():
                out.scans.append(scan)
                self.counts["scans"] += 1
                if self.detector is not None:
                    out.detections.append(self.detector.detect(scan))
        return out

    def _odometry(self, ticks, out: NodeOutput) -> None:
        odo = self.odometer.update(ticks)
        if odo is not None:
            out.odometry.append(odo)
            self.counts["odometry"] += 1

    def _drive(self, t: float) -> None:
        if self.command is None or t < self._next_command:
            return
        self._next_command = t + self.command_period
        v, w = self.command(t)
        half = 0.5 * w * self.geometry.track_width
        radius = 0.5 * self.geometry.wheel_diameter
        left, right = (v - half) / radius, (v + half) / radius
        try:
            units = md49_protocol.speed_units(left), md49_protocol.speed_units(right)
        except EncoderUsageError:  # NaN/inf: no speed at all; stopping is the safe reading
            self.counts["bad_commands"] += 1
            units = (0, 0)  # stop in mode 1, which `start` sets
        self.md49.set_speeds(*units)

    def close(self) -> None:
        for device in (self.lidar, self.md49):
            if device is not None:
                device.close()


class ReorderBuffer:
    """Events handed out in stamp order once they are `delay` seconds old.

    A node's own filter needs its inputs in stamp order, but they arrive out of it: an encoder
    sample latched inside a scan arrives after that scan's detections.
    """

    def __init__(self, delay: float) -> None:
        self.delay = delay
        self._pending: list = []

    def push(self, events) -> None:
        self._pending.extend(events)

    def release(self, now: float) -> list:
        """The events stamped at or before `now - delay`, oldest first."""
        pending = sorted(self._pending, key=lambda e: e.t)
        until = now - self.delay
        ready = [e for e in pending if e.t <= until]
        self._pending = pending[len(ready) :]
        return ready


def odometry_event(robot: int, odo: Odometry) -> OdometryInput:
    """An encoder sample as the estimators take it (mean velocities over the interval)."""
    return OdometryInput(robot, odo.t, odo.v, odo.w)


class Observer:
    """Associates one robot's cylinder detections with landmarks and with the other robot.

    `landmarks` maps landmark ids to (x, y); `observed` is the robot carrying the cylinder.
    `landmark_classes` (id → front-end cylinder class) keeps a landmark from being matched by a
    fit of another radius: a partial view at short range fitted with the robot's radius has a
    centre several cm off, and its tiny covariance would pull the pose.
    `estimate(t) -> (x, P)` gives the observer's own pose belief used for the landmark gate.
    """

    def __init__(
        self,
        observer: int,
        observed: int,
        landmarks: Mapping[int, tuple[float, float]],
        *,
        robot_class: str = "robot",
        gate: float = 9.21,
        landmark_exclusion: float = 0.4,
        landmark_classes: Mapping[int, str] | None = None,
    ) -> None:
        self.observer, self.observed = observer, observed
        self.landmarks = {k: np.asarray(v, dtype=float) for k, v in landmarks.items()}
        self.robot_class, self.gate = robot_class, gate
        self.landmark_exclusion = landmark_exclusion
        self.landmark_classes = dict(landmark_classes or {})
        self.counts: Counter[str] = Counter()

    def _near_landmark(self, d, x: np.ndarray) -> bool:
        """A robot-sized cylinder this close to a mapped landmark is that landmark, mis-fitted
        (partial views at short range fit the smaller radius); never robot 2."""
        if not self.landmarks:
            return False
        a = x[2] + d.bearing
        p = x[:2] + d.range * np.array([np.cos(a), np.sin(a)])
        near = min(np.hypot(*(p - q)) for q in self.landmarks.values()) < self.landmark_exclusion
        self.counts["robot_near_landmark"] += int(near)
        return near

    def events(
        self, found: ScanDetections, x: np.ndarray, P: np.ndarray
    ) -> list[LandmarkObservation | RobotObservation]:
        """Events for one scan's detections given the observer's pose belief (x, P)."""
        fusable = [d for d in found.detections if d.fusable]
        self.counts["detections"] += len(found.detections)
        self.counts["not_fusable"] += len(found.detections) - len(fusable)
        targets = []
        for k, position in self.landmarks.items():
            model = landmark_model(x, position)
            if model is not None:
                z_hat, H = model
                cls = self.landmark_classes.get(k)
                targets.append(Target(f"L{k}", np.asarray(z_hat), H @ P @ H.T, cls))
        result = associate(fusable, targets, gate=self.gate)
        self.counts.update({f"landmark_{k}": v for k, v in result.counts.items()})
        out: list[LandmarkObservation | RobotObservation] = [
            LandmarkObservation(self.observer, d.t, int(d.target[1:]), d.range, d.bearing, d.R)
            for d in result.detections
            if d.target is not None
        ]
        self.counts["landmark"] += len(out)
        robots = [
            d
            for d in result.detections
            if d.target is None and d.cls == self.robot_class and not self._near_landmark(d, x)
        ]
        if len(robots) == 1:
            d = robots[0]
            out.append(RobotObservation(self.observer, self.observed, d.t, d.range, d.bearing, d.R))
            self.counts["robot"] += 1
        elif len(robots) > 1:
            self.counts["robot_ambiguous"] += 1
        return out
