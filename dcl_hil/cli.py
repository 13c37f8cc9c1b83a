"""`dcl-hil`: thin sub-commands over the library.

Each command module exposes `add_parser(subparsers)`, which registers its arguments and sets
`func(args) -> int`. This file only parses, dispatches and turns deliberate errors into one line:
exit 2 for bad configuration (argparse's own convention), 1 for a runtime failure.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from dcl_hil import __version__
from dcl_hil.errors import ConfigError, DclHilError

# Top-level command modules by the sub-command each registers, in --help order.
COMMAND_MODULES: dict[str, str] = {
    "run": "dcl_hil.commands.run",
    "sweep": "dcl_hil.commands.sweep",
    "lidar": "dcl_hil.commands.lidar",
    "encoders": "dcl_hil.commands.encoders",
    "mrclam": "dcl_hil.commands.mrclam",
    "emulate": "dcl_hil.commands.emulate",
    "node": "dcl_hil.commands.node",
    "conformance": "dcl_hil.commands.conformance",
}

# `dcl-hil serve TARGET`: modules that register one serve target each.
SERVE_MODULES: tuple[str, ...] = ("dcl_hil.commands.serve_lidar", "dcl_hil.commands.serve_encoders")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Every sub-command, or only `command` (a name of `COMMAND_MODULES` or "serve"): a command
    imports only its own module, not the others' drivers, links and checks (python-can, Zenoh,
    conformance), which `dcl-hil run` would otherwise load before its first trial."""
    parser = argparse.ArgumentParser(
        prog="dcl-hil",
        description="A hardware-in-the-loop bench for decentralized cooperative localization.",
    )
    parser.add_argument("--version", action="version", version=f"dcl-hil {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module in COMMAND_MODULES.items():
        if command in (None, name):
            importlib.import_module(module).add_parser(commands)
    if SERVE_MODULES and command in (None, "serve"):
        serve = commands.add_parser("serve", help="serve emulated devices in real time on OS ports")
        targets = serve.add_subparsers(dest="target", metavar="TARGET", required=True)
        for name in SERVE_MODULES:
            importlib.import_module(name).add_parser(targets)
    return parser


def _command(argv: Sequence[str]) -> str | None:
    """The sub-command `argv` names first, if it names one (else every command is registered, so
    `--help`, `--version` and a wrong name read as before)."""
    if argv and argv[0] in (*COMMAND_MODULES, "serve"):
        return argv[0]
    return None


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command(argv))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"dcl-hil: error: {exc}", file=sys.stderr)
        return 2
    except DclHilError as exc:
        print(f"dcl-hil: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
