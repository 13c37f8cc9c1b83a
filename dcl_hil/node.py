"""The device side of the program that runs on each robot: drivers → timestamped samples.

A `RobotNode` owns one robot's drivers (an `RPLidar` if it carries one, and its wheel encoders
through an `MD49` board or a `CanWheelEncoder`), turns their bytes into timestamped samples
(`Scan`, `WheelTicks` → `Odometry`), and commands its motors through the MD49 as a robot's
controller would, following a velocity profile. It never reads the wall clock itself: `step(t)`
is called with the host time, by the lockstep bench or by the real-time loop of `dcl-hil node`.
Only the URLs (or port objects) differ between the bench and a robot. A velocity command that
gives a non-finite wheel speed (NaN, ±inf) stops both motors and is counted
(`counts["bad_commands"]`): skipping it would leave the board at its last speed until its 2 s
serial timeout. What is made of the samples (front end, association, the robot's own belief) is
`dcl_hil.estimator.perception`.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from dcl_hil.drivers.encoder import md49_protocol
from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.emg49 import Emg49Geometry, Odometer
from dcl_hil.drivers.encoder.errors import EncoderUsageError
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.samples import Odometry, Scan

VelocityCommand = Callable[[float], tuple[float, float]]


@dataclass
class NodeOutput:
    """What one `step` produced."""

    odometry: list[Odometry] = field(default_factory=list)
    scans: list[Scan] = field(default_factory=list)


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
        self.command, self.lidar_mode = command, lidar_mode
        self.poll_period, self.command_period = poll_period, command_period
        self.odometer = Odometer(geometry)
        self._next_poll = 0.0
        self._next_command = 0.0
        self.counts: Counter[str] = Counter()

    def start(self, t: float) -> None:
        """Configure the devices: `start_motors`, then `start_lidar`."""
        self.start_motors(t)
        self.start_lidar()

    def start_motors(self, t: float) -> None:
        """Take the MD49 board (signed mode) and schedule the first poll and command at `t`."""
        if self.md49 is not None:
            self.md49.set_mode(1)  # signed speeds, motor 1 = left, motor 2 = right
            self._next_poll = t
        self._next_command = t

    def start_lidar(self) -> None:
        """Request the scan. Resolving a mode by name queries the device and blocks on its
        answers, so a host starting several robots takes every board first (`start_motors`):
        a board not yet taken keeps driving its profile, and no encoder sample records that."""
        if self.lidar is not None:
            self.lidar.start_scan(self.lidar_mode, check_health=False, wait=False)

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
