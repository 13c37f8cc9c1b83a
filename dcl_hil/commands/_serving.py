"""What every serving command shares: its options checked before any port opens, its endpoints
opened with a one-line error, and the counters printed when it stops."""

from __future__ import annotations

import argparse
import json
import pathlib
import signal
import sys
from collections.abc import Sequence
from typing import TextIO

from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint
from dcl_hil.errors import ConfigError
from firmware_mocks.device import SerialDevice
from firmware_mocks.faults import Fault, FaultLog, load_schedule


def check_duration(duration: float | None) -> None:
    """`--duration` is a number of seconds > 0 (inf: forever), or absent (serve until stopped)."""
    if duration is not None and not duration > 0:  # NaN too
        raise ConfigError("--duration", f"must be > 0 s, got {duration!r}")


def check_tcp_port(port: int | None, field: str = "--rfc2217-port") -> None:
    if port is not None and not 0 <= port <= 65535:
        raise ConfigError(field, f"must be a TCP port 0..65535 (0: any free), got {port!r}")


def check_link(path: str | None, field: str = "--link") -> pathlib.Path | None:
    """`--link PATH`: a symlink to make in an existing folder, never over a file that is not one."""
    if path is None:
        return None
    link = pathlib.Path(path)
    if not link.parent.is_dir():
        raise ConfigError(field, f"folder {str(link.parent)!r} does not exist")
    if link.is_dir() or (link.exists() and not link.is_symlink()):
        raise ConfigError(field, f"{path!r} exists and is not a symlink; refusing to replace it")
    return link


def check_link_dir(path: str | None, field: str = "--link") -> pathlib.Path | None:
    """`--link DIR` of `emulate`: an existing folder (made if its parent exists)."""
    if path is None:
        return None
    folder = pathlib.Path(path)
    try:
        folder.mkdir(exist_ok=True)
    except OSError as exc:
        raise ConfigError(field, f"cannot use folder {path!r}: {exc.strerror}") from None
    if not folder.is_dir():
        raise ConfigError(field, f"{path!r} is not a folder")
    return folder


def open_endpoint(
    device: SerialDevice,
    rfc2217_port: int | None,
    field: str = "--rfc2217-port",
    link: pathlib.Path | None = None,
) -> SerialEndpoint:
    """A `SerialEndpoint` on 127.0.0.1 (with a `link` to its pty); a port in use or forbidden is
    a `ConfigError`."""
    check_tcp_port(rfc2217_port, field)
    try:
        return SerialEndpoint(device, rfc2217_port=rfc2217_port, link=link)
    except OSError as exc:
        if link is not None and exc.filename is not None:
            raise ConfigError("--link", f"cannot make {str(link)!r}: {exc.strerror}") from None
        raise ConfigError(
            field, f"cannot listen on 127.0.0.1:{rfc2217_port}: {exc.strerror or exc}"
        ) from None


def stop_on_sigterm(loop: RealtimeLoop) -> None:
    """SIGTERM ends the loop like Ctrl-C, so the endpoints close and the counters are printed."""
    signal.signal(signal.SIGTERM, lambda *_: loop.stop())


def print_stats(stats: dict, out: TextIO = sys.stderr) -> None:
    """The counters as one JSON line `{"stats": …}` (what clients did wrong, what was dropped)."""
    print(json.dumps({"stats": stats}, sort_keys=True), file=out, flush=True)


def add_fault_options(parser: argparse.ArgumentParser, link_help: str) -> None:
    """`--faults FILE`, `--fault-log FILE` and `--link PATH`, the same on every serving command."""
    parser.add_argument("--faults", metavar="FILE", help="fault schedule (YAML; docs/testing.md)")
    parser.add_argument(
        "--fault-log", metavar="FILE", help="write one JSON line per fault start and end"
    )
    parser.add_argument("--link", metavar="PATH", help=link_help)


def load_faults(
    args: argparse.Namespace, robots: Sequence[str] | None = None
) -> tuple[tuple[Fault, ...], FaultLog]:
    """The schedule of `--faults` (checked; `robots` where entries may name one) and the log of
    `--fault-log` (in memory only without it)."""
    schedule = load_schedule(args.faults, robots=robots) if args.faults else ()
    if not args.fault_log:
        return schedule, FaultLog()
    try:
        return schedule, FaultLog(args.fault_log)
    except OSError as exc:
        raise ConfigError(
            "--fault-log", f"cannot write {args.fault_log!r}: {exc.strerror}"
        ) from None
