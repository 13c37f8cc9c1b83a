"""Which firmware mocks a robot carries, built from the scenario and fed by the world's sources.

Every robot has an MD49 board (it drives the motors whatever carries the counts), a lidar if the
scenario mounts one, and a CAN wheel-tick node when `encoders.transport` is `can`. The factory is a
plain function of a `DeviceContext` so tests and tools can swap in other devices (any object that
follows `firmware_mocks.device.SerialDevice`; the MD49 one must also expose
`wheel_speed_targets(t) -> (left, right)` output-shaft rad/s).

Faults: `mock_devices` serves the lidar and the MD49 through `FaultySerial` with the context's
schedule, so the same faults reach every transport (lockstep wires, ptys, RFC 2217) and
`inject` works on every device. A schedule entry without `robot` applies to every robot; each
device draws from its own seed (the trial seed, the robot, the device), so runs stay deterministic.
The CAN node is wrapped likewise (`FaultyCanNode`).
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import can

from dcl_hil.scenario import Robot, Scenario
from firmware_mocks.device import RangeSource, SerialDevice, WheelSource
from firmware_mocks.faults import Fault, FaultLog, FaultyCanNode, FaultySerial


class TickNode(Protocol):
    """A CAN node that queues its frames on its own schedule (`CanEncoderNode`)."""

    def transmit(self, t: float) -> list[can.Message]:
        """Frames queued up to `t`, timestamped with their queue time."""


class MotorBoard(SerialDevice, Protocol):
    """A serial device that also tells the world how fast it wants the wheels to turn."""

    def wheel_speed_targets(self, t: float) -> tuple[float, float]:
        """(left, right) output-shaft speed targets [rad/s] at time t."""


@dataclass(frozen=True)
class DeviceContext:
    scenario: Scenario
    robot: Robot
    lidar_source: RangeSource | None
    wheel_source: WheelSource
    seed: int
    faults: Sequence[Fault] = ()  # the schedule (entries for any robot and device)
    fault_log: FaultLog | None = None  # shared by every device of the bench

    def faulty(self, device: Any, name: str) -> FaultySerial | FaultyCanNode:
        """`device` seen through this robot's part of the schedule."""
        robot = self.robot.name
        mine = [
            dataclasses.replace(f, robot=robot)
            for f in self.faults
            if f.device == name and f.robot in (None, robot)
        ]
        seed = zlib.crc32(f"{self.seed}/{robot}/{name}".encode())
        if name == "can":
            return FaultyCanNode(device, mine, robot=robot, seed=seed, log=self.fault_log)
        return FaultySerial(device, name, mine, robot=robot, seed=seed, log=self.fault_log)


@dataclass
class RobotDevices:
    md49: MotorBoard
    lidar: SerialDevice | None = None
    can_node: TickNode | None = None  # when encoders.transport is can


DeviceFactory = Callable[[DeviceContext], RobotDevices]


def mock_devices(ctx: DeviceContext) -> RobotDevices:
    """The project's firmware mocks for one robot.

    The RPLIDAR mock gets no noise of its own (`range_noise_* = 0`): the scenario's noise model is
    applied once, by the world's `LidarSource`, and its `min_range` is the mock's as well.
    """
    from firmware_mocks.md49 import MD49Board

    enc = ctx.robot.encoders
    md49 = MD49Board(
        ctx.wheel_source, baudrate=enc.md49_baudrate, counts_per_rev=enc.counts_per_rev
    )
    lidar = None
    if ctx.robot.lidar is not None and ctx.lidar_source is not None:
        from firmware_mocks.rplidar_a2 import RplidarA2

        lidar = RplidarA2(
            ctx.lidar_source,
            baudrate=ctx.robot.lidar.baudrate,
            seed=ctx.seed,
            range_noise_m=0.0,
            range_noise_rel=0.0,
            min_range_m=ctx.scenario.lidar.min_range,
        )
    can_node = None
    if enc.transport == "can":
        from firmware_mocks.can_encoder_node import CanEncoderNode

        can_node = ctx.faulty(
            CanEncoderNode(
                ctx.wheel_source,
                counts_per_rev=enc.counts_per_rev,
                ticks_period=1.0 / enc.rate_hz,
                seed=ctx.seed,
            ),
            "can",
        )
    return RobotDevices(
        md49=ctx.faulty(md49, "md49"),
        lidar=None if lidar is None else ctx.faulty(lidar, "lidar"),
        can_node=can_node,
    )
