"""`dcl-hil serve encoders`: the MD49 board (pty + RFC 2217) and the CAN node (SLCAN pty) in real
time, on an analytic wheel source turning at `--speed L,R` rim speeds [m/s].

With `--md49`, once a host sends SET SPEED the board's commanded wheel speeds (after its mode,
ramp, regulator and timeout logic) drive the wheels, so both encoders see what the host commanded.

`--faults FILE` schedules faults of the served devices (`device: md49` or `can`, no `robot`; time
0 is when the ports file is written); `--fault-log FILE` gets a JSON line per start and end;
`--link PATH` keeps a stable symlink to the pty (to the SLCAN pty with `--can`, the MD49 pty with
`--md49`; serving both, PATH is a folder holding `md49` and `can`).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
from collections.abc import Sequence

from dcl_hil.commands._serving import (
    add_fault_options,
    check_duration,
    check_tcp_port,
    load_faults,
    open_endpoint,
    print_stats,
    stop_on_sigterm,
)
from dcl_hil.emulator.serial_endpoint import RealtimeLoop, write_ports_file
from dcl_hil.errors import ConfigError
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.can_encoder_node import CanEncoderNode
from firmware_mocks.faults import Fault, FaultLog, FaultyCanNode, FaultySerial
from firmware_mocks.md49 import MD49Board
from firmware_mocks.slcan_adapter import SlcanAdapter


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("encoders", help="MD49 on a pty + RFC 2217, CAN node on SLCAN pty")
    p.add_argument("--md49", action="store_true", help="serve the MD49 board")
    p.add_argument("--can", action="store_true", help="serve the CAN node via an SLCAN adapter")
    p.add_argument("--ports-file", metavar="F", help="write the endpoints here as JSON")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S s")
    p.add_argument("--speed", default="0,0", metavar="L,R", help="rim speeds [m/s] until commanded")
    p.add_argument("--baud", type=int, default=38400, choices=(9600, 38400), help="MD49 jumper")
    p.add_argument("--rfc2217-port", type=int, default=0, help="TCP port (0: any free)")
    p.add_argument("--period", type=float, default=0.0005, help="service period [s]")
    p.add_argument("--seed", type=int, default=0, help="seed of the faults' random draws")
    add_fault_options(
        p, "stable symlink to the pty (serving both devices: a folder with md49 and can links)"
    )
    p.set_defaults(func=run)


def parse_speed(text: str) -> tuple[float, float]:
    try:
        left, right = (float(x) for x in text.split(","))
    except ValueError:
        raise ConfigError("--speed", f"expected L,R in m/s (e.g. 0.2,0.3), got {text!r}") from None
    if not (math.isfinite(left) and math.isfinite(right)) or max(abs(left), abs(right)) > 2.0:
        raise ConfigError("--speed", f"rim speeds beyond 2 m/s are not an EMG49, got {text!r}")
    return left, right


def check_served(schedule: Sequence[Fault], served: Sequence[str], source: str) -> None:
    """Every entry is for a device being served (the schedule file itself is already checked)."""
    for i, fault in enumerate(schedule):
        if fault.device not in served:
            raise ConfigError(
                f"{source}[{i}].device",
                f"{fault.device} is not served here (serving: {', '.join(served)})",
            )


def link_paths(link: str | None, served: Sequence[str]) -> dict[str, pathlib.Path | None]:
    """Each served device's pty link: PATH itself for one device, PATH/<device> for both."""
    if link is None:
        return dict.fromkeys(served)
    if len(served) == 1:
        return {served[0]: pathlib.Path(link)}
    folder = pathlib.Path(link)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--link", f"cannot make the folder {link!r}: {exc.strerror}") from None
    return {name: folder / name for name in served}


def slcan_adapter(link: pathlib.Path | None) -> SlcanAdapter:
    try:
        return SlcanAdapter(link=link)
    except OSError as exc:
        raise ConfigError("--link", f"cannot link {str(link)!r}: {exc}") from None


def serve(
    *,
    md49: bool,
    can: bool,
    speed: tuple[float, float],
    ports_file: str | None = None,
    duration: float | None = None,
    baudrate: int = 38400,
    rfc2217_port: int = 0,
    period: float = 0.0005,
    on_sigterm: bool = False,
    faults: Sequence[Fault] = (),
    fault_log: FaultLog | None = None,
    link: str | None = None,
    seed: int = 0,
    faults_source: str = "faults",
) -> dict[str, dict[str, str]]:
    """Serve until `duration` (or Ctrl-C); return the endpoint map that was published."""
    check_duration(duration)
    check_tcp_port(rfc2217_port)
    if not period > 0:
        raise ConfigError("--period", f"must be > 0 s, got {period!r}")
    served = [name for name, on in (("md49", md49), ("can", can)) if on]
    check_served(faults, served, faults_source)
    links = link_paths(link, served)
    log = fault_log if fault_log is not None else FaultLog()
    wheels = AnalyticWheels.from_rim_speeds(*speed)
    loop = RealtimeLoop(period)
    endpoints: dict[str, dict[str, str]] = {}
    closers = [log.close]
    stats = {}
    if md49:
        board = FaultySerial(
            MD49Board(wheels, baudrate=baudrate), "md49", faults, seed=seed, log=log
        )
        endpoint = open_endpoint(board, rfc2217_port, link=links["md49"])  # follows an unplug
        closers.append(endpoint.close)
        endpoints["md49"] = dict(endpoint.endpoints)
        stats["md49"] = lambda: {**endpoint.stats(), **board.stats()}

        def serve_md49(now: float) -> None:
            endpoint.service(now)
            if board.speed_commands:
                wheels.set_rates(now, *board.wheel_speed_targets(now))

        loop.add(serve_md49)
    if can:
        node = FaultyCanNode(CanEncoderNode(wheels), faults, seed=seed, log=log)
        adapter = slcan_adapter(links["can"])
        closers.append(adapter.close)
        endpoints["can"] = {"slcan": adapter.path}
        if adapter.link is not None:
            endpoints["can"]["link"] = str(adapter.link)
        stats["can"] = lambda: {**adapter.stats(), **node.stats(), "frames_skipped": node.skipped}

        def serve_can(now: float) -> None:
            adapter.service(now)  # host frames have no listener on this bus
            for msg in node.transmit(now):
                adapter.deliver(msg)

        loop.add(serve_can)
    try:
        if ports_file:
            write_ports_file(ports_file, endpoints)
        print(json.dumps(endpoints), flush=True)
        if on_sigterm:
            stop_on_sigterm(loop)
        loop.run(duration)
    finally:
        for close in closers:
            close()
    print_stats({name: counters() for name, counters in stats.items()})
    return endpoints


def run(args: argparse.Namespace) -> int:
    both = not (args.md49 or args.can)
    faults, fault_log = load_faults(args)
    serve(
        md49=args.md49 or both,
        can=args.can or both,
        speed=parse_speed(args.speed),
        ports_file=args.ports_file,
        duration=args.duration,
        baudrate=args.baud,
        rfc2217_port=args.rfc2217_port,
        period=args.period,
        on_sigterm=True,
        faults=faults,
        fault_log=fault_log,
        link=args.link,
        seed=args.seed,
        faults_source=pathlib.Path(args.faults).name if args.faults else "faults",
    )
    return 0
