"""The world, its sources, every robot's devices and autopilots: what lockstep and real time share.

`Rig.advance(now)` takes every physics step due by `now` (steps stay on the k·dt grid) and hands
each MD49 board's wheel-speed targets to the motors after each step; `Rig.drive(t)` lets the
autopilots send the profile's speeds to boards no host drives. The transports (timed wires in
lockstep, OS endpoints in real time) are the caller's. A fault schedule (`faults`) reaches the
devices through the factory's `DeviceContext`; every start and end goes to the one `fault_log`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from dcl_hil.emulator.autopilot import Autopilot
from dcl_hil.emulator.devices import DeviceContext, DeviceFactory, RobotDevices, mock_devices
from dcl_hil.emulator.sources import EncoderSource, LidarSource
from dcl_hil.emulator.world import World
from dcl_hil.scenario import Scenario
from firmware_mocks.faults import Fault, FaultLog

EPS = 1e-9


class Rig:
    """One trial's world with its devices; deterministic for (scenario, trial, seed)."""

    def __init__(
        self,
        scenario: Scenario,
        trial: int = 0,
        seed: int | None = None,
        *,
        devices: DeviceFactory = mock_devices,
        faults: Sequence[Fault] = (),
        fault_log: FaultLog | None = None,
    ) -> None:
        self.scenario = scenario
        self.fault_log = FaultLog() if fault_log is None else fault_log
        self.trial = scenario.trial(trial)
        self.seed = self.trial.seed if seed is None else seed
        self.world = World(scenario, self.trial)
        self.dt = self.world.dt
        # Two noise streams per robot (lidar, wheels), independent of physics and of each other.
        streams = np.random.SeedSequence(self.seed).spawn(2 * len(scenario.robots))
        self.lidar_sources: dict[str, LidarSource] = {}
        self.wheel_sources: dict[str, EncoderSource] = {}
        self.devices: dict[str, RobotDevices] = {}
        self.autopilots: dict[str, Autopilot] = {}
        for i, robot in enumerate(scenario.robots):
            name = robot.name
            lidar_src = None
            if robot.lidar is not None:
                lidar_src = LidarSource(
                    self.world, name, scenario.lidar, np.random.default_rng(streams[2 * i])
                )
                self.lidar_sources[name] = lidar_src
            wheel_src = EncoderSource(self.world, name, np.random.default_rng(streams[2 * i + 1]))
            self.wheel_sources[name] = wheel_src
            ctx = DeviceContext(
                scenario, robot, lidar_src, wheel_src, self.seed + i, faults, self.fault_log
            )
            devs = devices(ctx)
            self.devices[name] = devs
            self.autopilots[name] = Autopilot(
                devs.md49, self._profile(name), robot.wheels.diameter / 2, robot.wheels.track
            )
        # [the board's wheel_speed_targets, the robot's set_wheel_speeds, the targets last set]:
        # a board answers with the same tuple while its speeds hold, and PyBullet hears of a
        # target only when it changes (`RobotBody.set_wheel_speeds`)
        self._motors = [
            [pilot.md49.wheel_speed_targets, self.world.robots[name].set_wheel_speeds, None]
            for name, pilot in self.autopilots.items()
        ]
        self._apply_wheel_targets()
        self.next_drive = 0.0  # no autopilot sends before this time

    def _profile(self, robot: str) -> Callable[[float], tuple[float, float]]:
        return lambda t: self.trial.command(robot, t)

    def advance(self, now: float) -> int:
        """Take every physics step due by `now`; return how many were taken."""
        taken = 0
        world, dt = self.world, self.dt
        while (world.steps + 1) * dt <= now + EPS:
            world.step()
            self._apply_wheel_targets()
            taken += 1
        return taken

    def drive(self, t: float) -> None:
        """Let the autopilots send; a no-op before `next_drive` (callers may skip the call)."""
        if t < self.next_drive:  # no autopilot is due
            return
        for pilot in self.autopilots.values():
            pilot.drive(t)
        self.next_drive = min(pilot.next_drive for pilot in self.autopilots.values())

    def _apply_wheel_targets(self) -> None:
        t = self.world.steps * self.dt  # world.now
        for motor in self._motors:
            speeds = motor[0](t)
            if speeds is not motor[2]:
                motor[2] = speeds
                motor[1](*speeds)

    def close(self) -> None:
        self.world.close()
