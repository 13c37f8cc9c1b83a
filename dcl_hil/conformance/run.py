"""Run a conformance check against a device on a port or a bus: open, drive the probes, report.

`check_lidar` / `check_md49` take a pyserial URL (a device path, a pty, `rfc2217://…`) or an
already made `PortLink` (e.g. over a lockstep `WirePort`); `check_can` takes a python-can spec
`INTERFACE:CHANNEL` (as `dcl-hil encoders read --can` does) or a `BusLink`. A malformed URL or
spec is a `ConfigError` (the CLI's exit 2); a port that cannot be opened is a run in which every
check fails saying so, so a CI job still gets its report.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType

import serial

from dcl_hil.conformance import can as can_checks
from dcl_hil.conformance import lidar, md49
from dcl_hil.conformance.links import BusLink, PortLink
from dcl_hil.conformance.probe import Capture, Context, Exchange, LinkLost, drive
from dcl_hil.conformance.report import CheckResult, Report
from dcl_hil.drivers.encoder.errors import EncoderDisconnected
from dcl_hil.drivers.encoder.reader import open_can_bus, parse_can_spec
from dcl_hil.errors import ConfigError

_CANNOT_OPEN = (
    "check the device path or URL, that the adapter is plugged in and that you may open it"
)


def check_lidar(
    port: str | PortLink, *, baudrate: int = lidar.BAUDRATE, quick: bool = False
) -> Report:
    """Every `lidar.*` check of an RPLIDAR A2 on `port`."""
    ctx = lidar.LidarContext(byte_time=10.0 / baudrate, quick=quick)
    return _serial("lidar", port, baudrate, ctx, lidar)


def check_md49(
    port: str | PortLink,
    *,
    baudrate: int = md49.BAUDRATE,
    counts_per_rev: int = 980,
    quick: bool = False,
) -> Report:
    """Every `md49.*` check of an MD49 board on `port` (its wheels turn)."""
    ctx = md49.Md49Context(byte_time=10.0 / baudrate, quick=quick, counts_per_rev=counts_per_rev)
    return _serial("md49", port, baudrate, ctx, md49)


def check_can(
    bus: str | BusLink,
    *,
    bitrate: int = 500_000,
    quick: bool = False,
    duration: float | None = None,
) -> Report:
    """Every `can.*` check of the wheel-tick node, from what `bus` hears for `duration` s."""
    listen = duration or (can_checks.QUICK_DURATION if quick else can_checks.DURATION)
    device: dict[str, object] = {"kind": "can", "bus": bus if isinstance(bus, str) else "link"}
    if isinstance(bus, str):
        parse_can_spec(bus)  # a malformed spec is the user's: ConfigError
        device["bitrate"] = bitrate
        try:
            opened = open_can_bus(bus, bitrate)
        except EncoderDisconnected as exc:
            return Report(device, _all_failed(can_checks.CHECKS, f"{exc}; {_CANNOT_OPEN}"))
        link = BusLink(opened)
    else:
        link, opened = bus, None
    start = link.clock()
    try:
        frames = link.listen(listen)
        checks = can_checks.judge(frames, listen)
    except LinkLost as exc:
        checks = _all_failed(can_checks.CHECKS, f"the bus failed: {exc}")
    finally:
        if opened is not None:
            opened.shutdown()
    return Report(device, checks, link.clock() - start)


def _serial(
    kind: str,
    port: str | PortLink,
    baudrate: int,
    ctx: Context,
    checks: ModuleType,
) -> Report:
    """Drive the `PROBES` of the `checks` module (with its `PING`, `STOPPED` and `CHECKS`)."""

    def describe(name: str) -> str:  # per-mode names: lidar.scan.boost → lidar.scan.<mode>
        template = name.rsplit(".", 1)[0] + ".<mode>"
        return checks.CHECKS.get(name, checks.CHECKS.get(template, ("-", "")))[0]

    def run(exchange: Callable[[Exchange], Capture]) -> list[CheckResult]:
        return drive(
            checks.PROBES,
            exchange,
            ctx,
            ping=checks.PING,
            silent_reason=checks.STOPPED,
            describe=describe,
        )

    device: dict[str, object] = {"kind": kind, "port": port if isinstance(port, str) else "link"}
    device["baudrate"] = baudrate
    if isinstance(port, PortLink):
        link, owned = port, False
    else:
        try:
            link, owned = PortLink.open(port, baudrate), True
        except ValueError as exc:
            raise ConfigError("--port", f"{port!r}: {exc}") from None
        except (OSError, serial.SerialException) as exc:
            ctx.abort(f"cannot open {port!r}: {exc}; {_CANNOT_OPEN}")
            results = run(_unavailable)
            return Report(device, results)
    start = link.clock()
    try:
        results = run(link.exchange)
    finally:
        if owned:
            link.close()
    device.update(ctx.identity)
    return Report(device, results, link.clock() - start)


def _unavailable(exchange: Exchange) -> Capture:
    raise LinkLost("not open")


def _all_failed(checks: dict[str, tuple[str, str]], detail: str) -> list[CheckResult]:
    return [
        CheckResult(name, False, "not measured", what, detail) for name, (what, _) in checks.items()
    ]
