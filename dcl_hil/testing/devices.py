"""The emulated devices of the test kit, built from the options a test gives (shared by the
context managers, the pytest fixtures and `hil://` URLs), and their fault schedules.

Options take the command line's text forms as well as Python values (`room="6x4"` or
`(6.0, 4.0)`, `speed="0.2,0.3"` or `(0.2, 0.3)`), checked the same way: a mistake is a
`ConfigError` naming the option.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from dcl_hil.commands.serve_encoders import parse_speed
from dcl_hil.commands.serve_lidar import PROFILES, parse_pose, parse_room
from dcl_hil.errors import ConfigError
from dcl_hil.testing.recording import Recording
from firmware_mocks.analytic_sources import AnalyticWheels, RectangularRoom
from firmware_mocks.device import SerialDevice
from firmware_mocks.faults import Fault, FaultLog, FaultySerial, load_schedule, parse_schedule
from firmware_mocks.md49 import MD49Board
from firmware_mocks.rplidar_a2 import RplidarA2

WHEEL_DIAMETER = 0.125  # m, the EMG49 wheel `AnalyticWheels.from_rim_speeds` assumes
Faults = str | os.PathLike[str] | Iterable[Fault | dict[str, Any]] | None


def _text(value: Any) -> str:
    return value if isinstance(value, str) else ",".join(map(str, value))


def room_of(room: str | Sequence[float], pose: str | Sequence[float] | None) -> RectangularRoom:
    """The analytic room a lidar sees: `room` W x H [m], sensor `pose` x, y, θ (default: centre)."""
    w_h = parse_room(room if isinstance(room, str) else "x".join(map(str, room)))
    x_y_th = parse_pose(None if pose is None else _text(pose), w_h)
    return RectangularRoom(*w_h, x_y_th)


def rplidar(
    room: str | Sequence[float] = "6x4",
    pose: str | Sequence[float] | None = None,
    profile: str = "a2m8",
    seed: int = 0,
    **options: Any,
) -> RplidarA2:
    """An RPLIDAR A2M8 mock in an analytic room; `options` go to `RplidarA2` (e.g. boot_time)."""
    if profile not in PROFILES:
        raise ConfigError("profile", f"{profile!r} is not one of {', '.join(sorted(PROFILES))}")
    return RplidarA2(room_of(room, pose), profile=PROFILES[profile], seed=int(seed), **options)


def wheels_of(speed: str | Sequence[float]) -> AnalyticWheels:
    """Wheels whose rims turn at `speed` = (left, right) m/s until a host commands the board."""
    return AnalyticWheels.from_rim_speeds(*parse_speed(_text(speed)), diameter=WHEEL_DIAMETER)


def md49(wheels: AnalyticWheels, baudrate: int = 38400, **options: Any) -> MD49Board:
    """An MD49 board on `wheels` at its jumper's `baudrate`; `options` go to `MD49Board`."""
    if baudrate not in (9600, 38400):
        raise ConfigError("baudrate", f"an MD49 runs at 9600 or 38400 (jumper), not {baudrate!r}")
    return MD49Board(wheels, baudrate=baudrate, **options)


def schedule_of(faults: Faults, device: str) -> tuple[Fault, ...]:
    """A checked schedule for one served `device` from a YAML path, or a list of entries (dicts as
    in the YAML file, `device` optional, or `Fault`s); an entry for another device is an error."""
    if faults is None:
        return ()
    if isinstance(faults, str | os.PathLike):
        schedule = load_schedule(faults)
        source = os.fspath(faults)
    else:
        entries = [
            _as_entry(f) if isinstance(f, Fault) else _with_device(f, device) for f in faults
        ]
        schedule = parse_schedule(entries)
        source = "faults"
    for i, fault in enumerate(schedule):
        if fault.device != device:
            raise ConfigError(
                f"{source}[{i}].device", f"{fault.device!r} is not served here (only {device})"
            )
    return schedule


def _with_device(entry: Any, device: str) -> Any:
    """A dict entry with `device` filled in where it is left out (anything else: as it is)."""
    return {"device": device, **entry} if isinstance(entry, Mapping) else entry


def _as_entry(fault: Fault) -> dict[str, Any]:
    """A `Fault` as a schedule entry, so it is checked like one."""
    entry: dict[str, Any] = {"at": fault.at, "device": fault.device, "kind": fault.kind}
    if fault.duration is not None:
        entry["duration"] = fault.duration
    if fault.robot is not None:
        entry["robot"] = fault.robot
    return {**entry, **fault.params}


def follow_commands(board: MD49Board, wheels: AnalyticWheels) -> Callable[[float], None]:
    """Once a host has sent SET SPEED, the wheels turn as the board drives them (as `serve
    encoders` does); call the result with the time after each service."""

    def follow(t: float) -> None:
        if board.speed_commands:
            wheels.set_rates(t, *board.wheel_speed_targets(t))

    return follow


@dataclass(frozen=True)
class SerialChain:
    """A serial mock as a test kit serves it: mock → `sent` → `faults` → `wire` → transport."""

    mock: SerialDevice
    sent: Recording  # what the device put on its UART (ground truth)
    faults: FaultySerial
    wire: Recording  # what the line carried, faults applied

    @classmethod
    def of(
        cls,
        mock: SerialDevice,
        device: str,
        faults: Faults = None,
        *,
        seed: int = 0,
        log: FaultLog | None = None,
    ) -> SerialChain:
        sent = Recording(mock)
        faulty = FaultySerial(sent, device, schedule_of(faults, device), seed=seed, log=log)
        return cls(mock, sent, faulty, Recording(faulty))
