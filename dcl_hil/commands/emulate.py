"""`dcl-hil emulate [SCENARIO] [--trial K] [--duration S] [--ports-file F]`: real-time bench."""

from __future__ import annotations

import argparse

from dcl_hil.commands._serving import (
    add_fault_options,
    check_duration,
    check_link,
    check_link_dir,
    load_faults,
    print_stats,
)
from dcl_hil.commands.options import add_robots
from dcl_hil.scenario import DEFAULT_SCENARIO, load_scenario


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "emulate",
        help="run the PyBullet world in real time and serve every robot's devices on OS ports",
        description="Pace the scenario's world to the wall clock and serve each robot's RPLIDAR "
        "and MD49 on a pty and RFC 2217 (127.0.0.1). Robots follow the scenario's velocity "
        "profile until a host sends MD49 speed commands.",
    )
    p.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        help=f"packaged name or YAML path (default {DEFAULT_SCENARIO})",
    )
    add_robots(p)
    p.add_argument("--trial", type=int, default=0, help="trial index (default 0)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: the trial's)")
    p.add_argument(
        "--duration", type=float, default=None, help="seconds to run (default: until Ctrl-C)"
    )
    p.add_argument("--ports-file", metavar="F", help="write the endpoints here as JSON")
    add_fault_options(
        p, "keep a symlink per device in this folder (DIR/robot1-lidar, DIR/robot1-md49)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_duration(args.duration)
    scenario = load_scenario(args.scenario, args.robots)
    scenario.trial(args.trial)  # a bad index is a one-line ConfigError before any port opens
    # entries may name a robot; one without applies to every robot
    schedule, log = load_faults(args, robots=[r.name for r in scenario.robots])
    link_dir = check_link_dir(args.link)
    if link_dir is not None:  # each link: refused over a file that is not one, before any port
        for robot in scenario.robots:
            for device in ("md49", *(("lidar",) if robot.lidar is not None else ())):
                check_link(str(link_dir / f"{robot.name}-{device}"))
    from dcl_hil.emulator.realtime import emulate  # pybullet loads only once the input is valid

    try:
        bench = emulate(
            scenario,
            trial=args.trial,
            seed=args.seed,
            duration=args.duration,
            ports_file=args.ports_file,
            stop_on_sigterm=True,
            faults=schedule,
            fault_log=log,
            link_dir=link_dir,
        )
    finally:
        log.close()
    print_stats(bench.stats())
    return 0
