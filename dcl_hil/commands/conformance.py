"""`dcl-hil conformance lidar|md49|can`: check a device, real or emulated, against the references.

Prints a table (check, result, measured, expected), optionally writes `--json` and `--junit`;
exit 0 when every check passes, 1 otherwise, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import pathlib

from dcl_hil.conformance import check_can, check_lidar, check_md49
from dcl_hil.conformance import lidar as lidar_checks
from dcl_hil.conformance import md49 as md49_checks
from dcl_hil.conformance.report import Report
from dcl_hil.errors import ConfigError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "conformance", help="check a device (real or emulated) against the protocol references"
    )
    targets = parser.add_subparsers(dest="target", metavar="DEVICE", required=True)
    lidar = targets.add_parser("lidar", help="an RPLIDAR A2 on a serial port or URL")
    lidar.add_argument("--port", required=True, metavar="URL", help="device path or pyserial URL")
    lidar.add_argument("--baud", type=int, default=lidar_checks.BAUDRATE, help="A2M8: 115200")
    md49 = targets.add_parser("md49", help="an MD49 board on a serial port or URL (wheels turn)")
    md49.add_argument("--port", required=True, metavar="URL", help="device path or pyserial URL")
    md49.add_argument(
        "--baud", type=int, default=md49_checks.BAUDRATE, choices=(9600, 38400), help="its jumper"
    )
    md49.add_argument("--cpr", type=int, default=980, help="encoder counts per output revolution")
    can = targets.add_parser("can", help="the CAN wheel-tick node on a python-can bus")
    can.add_argument(
        "--can", required=True, metavar="INTERFACE:CHANNEL", help="e.g. slcan:/dev/pts/3"
    )
    can.add_argument("--bitrate", type=int, default=500_000, help="slcan bit rate")
    can.add_argument("--duration", type=float, default=None, metavar="S", help="seconds to listen")
    for target in (lidar, md49, can):
        target.add_argument(
            "--quick", action="store_true", help="a shorter run: fewer modes and windows"
        )
        target.add_argument("--json", metavar="FILE", help="write the report as JSON")
        target.add_argument("--junit", metavar="FILE", help="write the report as JUnit XML")
        target.set_defaults(func=run)


def _output(option: str, path: str | None) -> pathlib.Path | None:
    if path is None:
        return None
    out = pathlib.Path(path)
    if out.is_dir() or not out.parent.is_dir():
        raise ConfigError(option, f"cannot write {path!r}: the folder must exist")
    return out


def _positive(option: str, value: float | None) -> None:
    if value is not None and value <= 0:
        raise ConfigError(option, f"must be > 0, got {value!r}")


def run(args: argparse.Namespace) -> int:
    json_path, junit_path = _output("--json", args.json), _output("--junit", args.junit)
    if args.target == "can":
        _positive("--bitrate", args.bitrate)
        _positive("--duration", args.duration)
        report = check_can(args.can, bitrate=args.bitrate, quick=args.quick, duration=args.duration)
    elif args.target == "md49":
        _positive("--cpr", args.cpr)
        report = check_md49(
            args.port, baudrate=args.baud, counts_per_rev=args.cpr, quick=args.quick
        )
    else:
        _positive("--baud", args.baud)
        report = check_lidar(args.port, baudrate=args.baud, quick=args.quick)
    _write(report, json_path, junit_path)
    print(report.table(), flush=True)
    return 0 if report.passed else 1


def _write(report: Report, json_path: pathlib.Path | None, junit_path: pathlib.Path | None):
    if json_path is not None:
        json_path.write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    if junit_path is not None:
        junit_path.write_bytes(report.junit_xml())
