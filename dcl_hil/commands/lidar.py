"""`dcl-hil lidar info|scan`: query an RPLIDAR A2 (real or emulated) on any pyserial URL."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

from dcl_hil.drivers.rplidar import RPLidar
from dcl_hil.errors import ConfigError
from dcl_hil.samples import Scan

MAX_WAIT_S = 600.0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("lidar", help="query an RPLIDAR A2 on a port or URL")
    sub = parser.add_subparsers(dest="lidar_command", metavar="ACTION", required=True)
    for name, helptext in (("info", "device info, health, scan modes"), ("scan", "grab scans")):
        p = sub.add_parser(name, help=helptext)
        where = p.add_mutually_exclusive_group(required=True)
        where.add_argument("--port", help="device path or URL (rfc2217://, socket://)")
        where.add_argument(
            "--ports-file",
            help="endpoints JSON written by `dcl-hil serve lidar` (waits --wait s for it)",
        )
        p.add_argument("--wait", type=float, default=10.0, help="seconds to wait for the file")
        p.add_argument("--baud", type=int, default=115200, help="line rate (A2M8: 115200)")
        p.add_argument("--json", action="store_true", help="print JSON instead of text")
        if name == "scan":
            p.add_argument("--mode", help="scan mode name or id (default: the typical mode)")
            p.add_argument("--scans", type=int, default=5, help="number of scans (default 5)")
        p.set_defaults(func=_info if name == "info" else _scan)


def describe(lidar: RPLidar) -> dict:
    """Identity, health and scan modes as plain data."""
    info, health = lidar.info(), lidar.health()
    modes = lidar.scan_modes()
    return {
        "model": f"0x{info.model:02X}",
        "model_name": info.model_name,
        "firmware": f"{info.firmware_major}.{info.firmware_minor:02d}",
        "hardware": info.hardware,
        "serial": info.serial_hex,
        "health": {"status": health.status_name, "error_code": health.error_code},
        "typical_mode": lidar.typical_mode().name,
        "scan_modes": [
            {
                "id": m.id,
                "name": m.name,
                "us_per_sample": m.us_per_sample,
                "max_distance_m": m.max_distance_m,
                "answer_type": f"0x{m.answer_type:02X}",
            }
            for m in modes
        ],
    }


def summarize(scan: Scan) -> dict:
    """Per-scan figures a user checks first."""
    r = scan.range[scan.valid]
    stats = [float(np.min(r)), float(np.median(r)), float(np.max(r))] if len(r) else [0.0] * 3
    return {
        "stamp": scan.stamp,
        "mode": scan.mode,
        "points": len(scan.t),
        "valid": int(scan.valid.sum()),
        "frequency_hz": round(scan.frequency_hz, 3),
        "range_min_m": stats[0],
        "range_median_m": stats[1],
        "range_max_m": stats[2],
        "rejected_bytes": scan.rejected_bytes,
    }


def _lidar_url(path: pathlib.Path) -> str:
    return json.loads(path.read_text())["lidar"]["rfc2217"]


def resolve_port(args: argparse.Namespace, *, poll_s: float = 0.05) -> str:
    """`--port`, or the lidar's RFC 2217 URL from `--ports-file` once the server wrote it.

    A missing (or still half-written) file is waited for, up to `--wait` seconds, saying so on
    stderr, since the server may still be starting."""
    if args.port:
        return args.port
    if not 0 <= args.wait <= MAX_WAIT_S:
        raise ConfigError("--wait", f"{args.wait!r} must be within 0..{MAX_WAIT_S:g} s")
    path = pathlib.Path(args.ports_file)
    deadline = time.monotonic() + args.wait
    told = False
    while True:
        try:
            return _lidar_url(path)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            if time.monotonic() >= deadline:
                if not path.exists():
                    raise ConfigError(
                        "--ports-file",
                        f"{str(path)!r} did not appear within {args.wait:g} s; start "
                        f"`dcl-hil serve lidar --ports-file {path}` first, or raise --wait",
                    ) from None
                raise ConfigError(
                    "--ports-file", f"{str(path)!r} has no lidar.rfc2217 endpoint ({exc})"
                ) from None
        if not told:
            told = True
            print(
                f"dcl-hil: waiting up to {args.wait:g} s for the lidar endpoint in {str(path)!r} "
                "(written by `dcl-hil serve lidar --ports-file`)",
                file=sys.stderr,
                flush=True,
            )
        time.sleep(poll_s)


def _info(args: argparse.Namespace) -> int:
    with RPLidar(resolve_port(args), args.baud) as lidar:
        d = describe(lidar)
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    print(
        f"{d['model_name']} (model {d['model']}) firmware {d['firmware']} hardware {d['hardware']}"
    )
    print(f"serial {d['serial']}  health {d['health']['status']} ({d['health']['error_code']})")
    for m in d["scan_modes"]:
        mark = "*" if m["name"] == d["typical_mode"] else " "
        print(
            f" {mark}{m['id']} {m['name']:<12} {m['us_per_sample']:6.1f} us/sample "
            f"{m['max_distance_m']:5.1f} m  answer {m['answer_type']}"
        )
    return 0


def _scan(args: argparse.Namespace) -> int:
    if args.scans < 1:
        raise ConfigError("--scans", f"must be >= 1, got {args.scans!r}")
    mode: str | int | None = args.mode
    if mode is not None and mode.isdigit():
        mode = int(mode)
    with RPLidar(resolve_port(args), args.baud) as lidar:
        names = [m.name for m in lidar.scan_modes()]
        ids = [m.id for m in lidar.scan_modes()]
        if mode is not None and mode not in ids and str(mode).lower() not in map(str.lower, names):
            raise ConfigError("--mode", f"{args.mode!r} is not offered; choose from {names}")
        lidar.start_scan(mode)
        rows = [summarize(s) for s in lidar.iter_scans(args.scans)]
    for row in rows:
        if args.json:
            print(json.dumps(row))
        else:
            print(
                f"{row['mode']:<12} {row['points']:4d} pts ({row['valid']} valid) "
                f"{row['frequency_hz']:6.2f} Hz  range min/med/max {row['range_min_m']:.3f}/"
                f"{row['range_median_m']:.3f}/{row['range_max_m']:.3f} m  "
                f"rejected {row['rejected_bytes']} B"
            )
    return 0
