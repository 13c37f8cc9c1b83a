"""`dcl-hil node --robot ID [--lidar URL] (--md49 URL | --can IF:CH | --ports-file F) …`: one
robot's node, live."""

from __future__ import annotations

import argparse

from dcl_hil.commands.options import add_robots
from dcl_hil.link import PRESETS
from dcl_hil.link.zenoh_link import DEFAULT_BASE_PORT
from dcl_hil.scenario import DEFAULT_SCENARIO, load_scenario


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "node",
        help="run one robot's node in real time on real ports (bench or robot)",
        description="Open the robot's lidar and encoders by URL, command its motors along the "
        "scenario trial's velocity profile, run the front end and this robot's DCL agent, and "
        "exchange DCL messages with the other robots' nodes over Zenoh (peer mode, no multicast "
        "scouting). The initial pose is the trial's known initial pose at t = 0 of the node clock, "
        "or with --initial-frames unknown the robot's own frame, aligned through the exchanges.",
    )
    p.add_argument("--robot", type=int, required=True, metavar="ID", help="robot id (1, 2, …)")
    p.add_argument("--lidar", metavar="URL", help="RPLIDAR pyserial URL or device path")
    enc = p.add_mutually_exclusive_group()
    enc.add_argument("--md49", metavar="URL", help="MD49 board pyserial URL or device path")
    enc.add_argument(
        "--can", metavar="IF:CH", help="python-can bus, e.g. socketcan:can0 or slcan:/dev/pts/5"
    )
    p.add_argument(
        "--ports-file",
        metavar="F",
        help="take the device URLs (and the epoch, unless --epoch) from the ports file of "
        "`dcl-hil emulate`; --lidar/--md49/--can override its entries",
    )
    p.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        help=f"packaged name or YAML path (default {DEFAULT_SCENARIO})",
    )
    add_robots(p)
    p.add_argument("--trial", type=int, default=0, help="trial index (default 0)")
    p.add_argument(
        "--duration", type=float, default=None, help="seconds to run (default: until Ctrl-C)"
    )
    p.add_argument(
        "--listen", nargs="+", metavar="EP", help="Zenoh endpoints to listen on "
        f"(default tcp/127.0.0.1:{DEFAULT_BASE_PORT}+ID)",
    )  # fmt: skip
    p.add_argument(
        "--connect", nargs="+", metavar="EP", help="Zenoh endpoints to connect to "
        f"(default tcp/127.0.0.1:{DEFAULT_BASE_PORT}+J for every robot J < ID)",
    )  # fmt: skip
    p.add_argument(
        "--base-port",
        type=int,
        default=DEFAULT_BASE_PORT,
        help=f"default endpoints use BASE+robot id (default {DEFAULT_BASE_PORT})",
    )
    p.add_argument(
        "--link-impairment", choices=sorted(PRESETS), help="WiFi model applied to received messages"
    )
    p.add_argument(
        "--method",
        choices=("DCL", "DCL-LM"),
        help="agent (default DCL-LM; DCL with --initial-frames unknown)",
    )
    p.add_argument(
        "--initial-frames",
        default="known",
        metavar="known|unknown",
        help="known: the trial's initial pose (default); unknown: start in the robot's own frame "
        "and align with the team through the DCL exchanges",
    )
    p.add_argument(
        "--epoch",
        type=float,
        default=None,
        help="team time origin in --clock seconds (default: this node's start); "
        "nodes exchanging DCL messages must share it",
    )
    p.add_argument(
        "--clock",
        default="monotonic",
        choices=("monotonic", "realtime"),
        help="time base: monotonic (one host, default) or realtime (synchronized machines)",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per estimate on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dcl_hil.node_runtime import NodeSpec, run_node, with_ports_file

    spec = NodeSpec(
        scenario=load_scenario(args.scenario, args.robots),
        robot=args.robot,
        trial=args.trial,
        lidar=args.lidar,
        md49=args.md49,
        can=args.can,
        listen=args.listen,
        connect=args.connect,
        base_port=args.base_port,
        impairment=args.link_impairment,
        method=args.method or ("DCL" if args.initial_frames == "unknown" else "DCL-LM"),
        epoch=args.epoch,
        clock=args.clock,
        initial_frames=args.initial_frames,
    )
    if args.ports_file:
        spec = with_ports_file(spec, args.ports_file)
    run_node(spec, duration=args.duration, json_lines=args.json)
    return 0
