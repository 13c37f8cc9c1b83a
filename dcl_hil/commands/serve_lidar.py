"""`dcl-hil serve lidar`: the RPLIDAR A2M8 mock in an analytic room, on a pty and RFC 2217.

`--faults FILE` serves it through its fault schedule (entries name no robot and only the lidar),
counted from the moment the ports file is written; `--fault-log FILE` writes each start and end;
`--link PATH` keeps a symlink to the current pty (it survives `unplug`), listed as `link` in the
ports file.
"""

from __future__ import annotations

import argparse
import json
import pathlib

from dcl_hil.commands._serving import (
    add_fault_options,
    check_duration,
    check_link,
    load_faults,
    open_endpoint,
    print_stats,
    stop_on_sigterm,
)
from dcl_hil.emulator.serial_endpoint import RealtimeLoop, with_fault_stats, write_ports_file
from dcl_hil.errors import ConfigError
from firmware_mocks.analytic_sources import RectangularRoom
from firmware_mocks.faults import FaultySerial
from firmware_mocks.rplidar_a2 import A2M8, A2M8_LEGACY, RplidarA2

PROFILES = {"a2m8": A2M8, "a2m8-legacy": A2M8_LEGACY}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("lidar", help="an emulated RPLIDAR A2M8 in an analytic room")
    p.add_argument("--room", default="6x4", help="room W x H in metres (default 6x4)")
    p.add_argument("--pose", help="sensor pose x,y,theta [m, m, rad] (default: room centre, 0)")
    p.add_argument("--ports-file", help="write the endpoints here as JSON")
    p.add_argument("--duration", type=float, help="serve this many seconds (default: forever)")
    p.add_argument("--rfc2217-port", type=int, default=0, help="TCP port (default: any free)")
    p.add_argument("--profile", default="a2m8", choices=sorted(PROFILES), help="firmware")
    p.add_argument("--seed", type=int, default=0, help="noise and fault seed")
    add_fault_options(p, "keep a symlink here to the current pty (survives `unplug`)")
    p.set_defaults(func=_serve)


def parse_room(text: str) -> tuple[float, float]:
    try:
        w, h = (float(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError("--room", f"expected WxH in metres like 6x4, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise ConfigError("--room", f"width and height must be > 0, got {text!r}")
    return w, h


def parse_pose(text: str | None, room: tuple[float, float]) -> tuple[float, float, float]:
    if text is None:
        return room[0] / 2, room[1] / 2, 0.0
    try:
        x, y, theta = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError("--pose", f"expected x,y,theta like 1.5,2,0.3, got {text!r}") from None
    if not (0 < x < room[0] and 0 < y < room[1]):
        raise ConfigError("--pose", f"({x}, {y}) is outside the {room[0]}x{room[1]} m room")
    return x, y, theta


def _serve(args: argparse.Namespace) -> int:
    room = parse_room(args.room)
    pose = parse_pose(args.pose, room)
    check_duration(args.duration)
    link = check_link(args.link)
    schedule, log = load_faults(args)
    for i, fault in enumerate(schedule):
        if fault.device != "lidar":
            where = f"{pathlib.Path(args.faults).name}[{i}].device"
            raise ConfigError(where, f"{fault.device!r}: `serve lidar` serves only the lidar")
    mock = RplidarA2(RectangularRoom(*room, pose), profile=PROFILES[args.profile], seed=args.seed)
    # the loop's clock starts at 0 right after the ports file is written: the schedule's t0
    device = FaultySerial(mock, "lidar", schedule, seed=args.seed, log=log)
    loop = RealtimeLoop(period=0.001)
    try:
        with open_endpoint(device, args.rfc2217_port, link=link) as endpoint:
            mapping = {"lidar": {**endpoint.endpoints, **({"link": str(link)} if link else {})}}
            if args.ports_file:
                write_ports_file(args.ports_file, mapping)
            print(json.dumps(mapping), flush=True)
            loop.add(endpoint.service)
            stop_on_sigterm(loop)
            loop.run(args.duration)
    finally:
        log.close()
    print_stats({"lidar": with_fault_stats(endpoint.stats(), device)})
    return 0
