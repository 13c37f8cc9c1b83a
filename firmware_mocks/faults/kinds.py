"""Every fault kind a schedule may name: which devices have it and what parameters it takes.

One table, read by the schedule validator, the Python `inject` API and the docs. A parameter is
(`type`, default, allowed): numbers carry closed bounds, text carries its choices. Each kind says
which failure of the real device it reproduces (`shared/reference/device-faults.md`).

Wire kinds act on the bytes between a serial device and its transport, device kinds on the
device itself (through its `fault_started` / `fault_ended` hooks). A kind with `instant=True`
happens at `at` and has no duration (`reboot`, `burst`, `timeout`, `counter_reset`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

DEVICES = ("lidar", "md49", "can")


@dataclass(frozen=True, slots=True)
class Param:
    """One parameter of a kind: a number in [lo, hi] (integer if `integer`) or one of `choices`."""

    default: float | int | str
    lo: float | None = None
    hi: float | None = None
    integer: bool = False
    choices: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Kind:
    name: str
    devices: tuple[str, ...]
    summary: str
    params: dict[str, Param] = field(default_factory=dict)
    wire: bool = False  # acts on the byte stream, not on the device
    instant: bool = False


_SERIAL = ("lidar", "md49")
_RATE = Param(0.01, 0.0, 1.0)

KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        # -- wire: every serial device -------------------------------------------------------
        Kind(
            "corrupt",
            _SERIAL,
            "each byte flipped to another value with probability `rate`",
            {"rate": _RATE},
            wire=True,
        ),
        Kind(
            "drop",
            DEVICES,
            "each byte (CAN: frame) lost with probability `rate`",
            {"rate": Param(0.01, 0.0, 1.0)},
            wire=True,
        ),
        Kind(
            "insert",
            _SERIAL,
            "a spurious byte after each byte with probability `rate`",
            {"rate": _RATE},
            wire=True,
        ),
        Kind(
            "stall",
            DEVICES,
            "the device sends nothing; the first `fifo` bytes (CAN: frames) "
            "wait in the adapter and go at the end, the rest are lost",
            {"fifo": Param(64, 0, 1 << 20, integer=True)},
            wire=True,
        ),
        Kind(
            "burst",
            _SERIAL,
            "a run of `length` random bytes on the line",
            {"length": Param(64, 1, 1 << 20, integer=True)},
            wire=True,
            instant=True,
        ),
        # -- RPLIDAR A2 ----------------------------------------------------------------------
        Kind(
            "health",
            ("lidar",),
            "GET_HEALTH reports `status` with `code`; error stops "
            "scanning until RESET (Protection Stop)",
            {
                "status": Param("error", choices=("warning", "error")),
                "code": Param(1, 0, 0xFFFF, integer=True),
            },
        ),
        Kind(
            "motor_stall",
            ("lidar",),
            "the rotor slows and stops; the samples follow it; Protection Stop once it has stopped",
        ),
        Kind(
            "reboot",
            ("lidar", "can"),
            "brown-out: output stops, the device restarts in its "
            "power-on state (lidar: boot banner; CAN: seq and counters from 0)",
            instant=True,
        ),
        Kind(
            "unplug",
            _SERIAL,
            "the device disappears (pty gone, RFC 2217 clients dropped) and "
            "comes back in its power-on state",
        ),
        Kind(
            "keep_streaming",
            ("lidar",),
            "a host that goes without STOP leaves the scan "
            "running: the next host first reads stale scan bytes",
        ),
        # -- MD49 ----------------------------------------------------------------------------
        Kind("no_reply", ("md49",), "the board neither answers nor acts on commands"),
        Kind(
            "short_reply",
            ("md49",),
            "replies cut to their first `keep` bytes",
            {"keep": Param(1, 0, 7, integer=True)},
        ),
        Kind(
            "voltage",
            ("md49",),
            "the supply sags to `volts` (under 16 V sets the error bit)",
            {"volts": Param(14.0, 0.0, 40.0)},
        ),
        Kind(
            "motor_fault",
            ("md49",),
            "motor `motor` reports a `fault` (short or trip) and stops",
            {
                "motor": Param(1, 1, 2, integer=True),
                "fault": Param("trip", choices=("short", "trip")),
            },
        ),
        Kind("timeout", ("md49",), "the 2 s serial watchdog fires: both motors stop", instant=True),
        # -- CAN tick node -------------------------------------------------------------------
        Kind("bus_off", ("can",), "the node leaves the bus: frames meant for that time are lost"),
        Kind("counter_reset", ("can",), "tick counters restart from 0 (flag bit 2)", instant=True),
        Kind("stuck", ("can",), "the tick counts freeze while the wheels turn"),
        Kind(
            "late",
            ("can",),
            "frames reach the bus `delay` seconds late",
            {"delay": Param(0.05, 0.0, 10.0)},
        ),
    )
}


def kinds_of(device: str) -> tuple[str, ...]:
    """The kinds a device has, in table order."""
    return tuple(name for name, k in KINDS.items() if device in k.devices)
