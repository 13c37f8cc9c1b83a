"""Which firmware mocks a robot carries, built from the scenario and fed by the world's sources.

Every robot has an MD49 board (it drives the motors whatever carries the counts), a lidar if the
scenario mounts one, and a CAN wheel-tick node when `encoders.transport` is `can`. The factory is a
plain function of a `DeviceContext` so tests and tools can swap in other devices (any object that
follows `firmware_mocks.device.SerialDevice`; the MD49 one must also expose
`wheel_speed_targets(t) -> (left, right)` output-shaft rad/s).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from dcl_hil.scenario import Robot, Scenario
from firmware_mocks.device import RangeSource, SerialDevice, WheelSource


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


@dataclass
class RobotDevices:
    md49: MotorBoard
    lidar: SerialDevice | None = None
    can_node: Any = None  # the CAN tick node (when encoders.transport is can)


DeviceFactory = Callable[[DeviceContext], RobotDevices]


def mock_devices(ctx: DeviceContext) -> RobotDevices:
    """The project's firmware mocks for one robot."""
    from firmware_mocks.md49 import MD49

    md49 = MD49(ctx.wheel_source)
    lidar = None
    if ctx.robot.lidar is not None and ctx.lidar_source is not None:
        from firmware_mocks.rplidar_a2 import RPLidarA2

        lidar = RPLidarA2(ctx.lidar_source)
    return RobotDevices(md49=md49, lidar=lidar)
