"""`dcl-hil encoders read`: print wheel-encoder samples from an MD49 board or a CAN node."""

from __future__ import annotations

import argparse
import json
import math

from dcl_hil.drivers.encoder.emg49 import Emg49Geometry
from dcl_hil.drivers.encoder.reader import open_samples, with_odometry
from dcl_hil.errors import ConfigError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    enc = subparsers.add_parser("encoders", help="EMG49 wheel encoders (MD49 serial or CAN)")
    actions = enc.add_subparsers(dest="action", metavar="ACTION", required=True)
    read = actions.add_parser("read", help="print one line (or JSON object) per sample")
    source = read.add_mutually_exclusive_group(required=True)
    source.add_argument("--md49", metavar="URL", help="serial port or pyserial URL of the MD49")
    source.add_argument("--can", metavar="INTERFACE:CHANNEL", help="e.g. socketcan:can0")
    read.add_argument("--samples", type=int, default=None, metavar="N", help="stop after N")
    read.add_argument("--json", action="store_true", help="one JSON object per line")
    read.add_argument("--baud", type=int, default=38400, choices=(9600, 38400))
    read.add_argument("--bitrate", type=int, default=500_000, help="slcan bit rate")
    read.add_argument("--rate", type=float, default=6.0, help="MD49 poll rate [Hz]")
    read.add_argument("--track-width", type=float, default=0.34, help="wheel separation [m]")
    read.add_argument("--cpr", type=int, default=980, help="counts per output revolution")
    read.set_defaults(func=run_read)


def _check(args: argparse.Namespace) -> None:
    """Refuse values that would print nothing or run wrongly, before any port is opened."""
    if args.samples is not None and args.samples < 1:
        raise ConfigError(
            "--samples", f"must be at least 1 (omit it to read forever), got {args.samples}"
        )
    for flag, value in (("--rate", args.rate), ("--track-width", args.track_width)):
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(flag, f"must be a finite number > 0, got {value!r}")
    for flag, value in (("--cpr", args.cpr), ("--bitrate", args.bitrate)):
        if value < 1:
            raise ConfigError(flag, f"must be a positive integer, got {value}")


def run_read(args: argparse.Namespace) -> int:
    _check(args)
    geometry = Emg49Geometry(track_width=args.track_width, counts_per_rev=args.cpr)
    with open_samples(
        md49=args.md49,
        can_spec=args.can,
        baudrate=args.baud,
        bitrate=args.bitrate,
        rate_hz=args.rate,
        count=args.samples,
    ) as samples:
        for ticks, odo in with_odometry(samples, geometry):
            v = None if odo is None else odo.v
            w = None if odo is None else odo.w
            if args.json:
                row = {"t": ticks.stamp, "left": ticks.left, "right": ticks.right, "v": v, "w": w}
                row |= {"seq": ticks.seq, "flags": ticks.flags}
                print(json.dumps(row), flush=True)
            else:
                vw = "v=     -    w=     -" if odo is None else f"v={v:+.4f} w={w:+.4f}"
                print(f"t={ticks.stamp:.6f} left={ticks.left} right={ticks.right} {vw}", flush=True)
    return 0
