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

# Top-level command modules, in --help order. Each registers one sub-command.
COMMAND_MODULES: tuple[str, ...] = (
    "dcl_hil.commands.run",
    "dcl_hil.commands.sweep",
    "dcl_hil.commands.lidar",
    "dcl_hil.commands.encoders",
    "dcl_hil.commands.mrclam",
    "dcl_hil.commands.emulate",
    "dcl_hil.commands.node",
    "dcl_hil.commands.conformance",
)

# `dcl-hil serve TARGET`: modules that register one serve target each.
SERVE_MODULES: tuple[str, ...] = ("dcl_hil.commands.serve_lidar", "dcl_hil.commands.serve_encoders")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dcl-hil",
        description="A hardware-in-the-loop bench for decentralized cooperative localization.",
    )
    parser.add_argument("--version", action="version", version=f"dcl-hil {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(commands)
    if SERVE_MODULES:
        serve = commands.add_parser("serve", help="serve emulated devices in real time on OS ports")
        targets = serve.add_subparsers(dest="target", metavar="TARGET", required=True)
        for name in SERVE_MODULES:
            importlib.import_module(name).add_parser(targets)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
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
