"""Command-line options several commands share, so each is spelled and checked one way.

`--methods` is one comma list everywhere (`run`, `sweep`, `mrclam`): `--methods DCL,CCL`,
case-insensitive, spaces around the commas allowed. `--jobs`, `--executor` and `--ray-address`
say where the trials of `run` and `sweep` run (`experiment.executor`).
"""

from __future__ import annotations

import argparse

from dcl_hil.errors import ConfigError
from dcl_hil.estimator import METHODS
from dcl_hil.experiment.executor import KINDS, Executor, check_options, make_executor
from dcl_hil.scenario import MAX_SEED, MAX_TRIALS


def add_methods(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """`--methods A,B,…` (default: `default`, or every method when None)."""
    shown = default or "all: " + ",".join(METHODS)
    parser.add_argument(
        "--methods",
        default=default,
        metavar="A,B,…",
        help=f"comma list of {','.join(METHODS)} (default {shown})",
    )


def parse_methods(text: str | None) -> tuple[str, ...]:
    """The methods of a `--methods` comma list, in its order, each once (None/empty: all)."""
    if not text or not text.strip():
        return tuple(METHODS)
    names = tuple(dict.fromkeys(m.strip().upper() for m in text.split(",") if m.strip()))
    if not names:
        raise ConfigError("--methods", f"{text!r} names no method; choose from {','.join(METHODS)}")
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        raise ConfigError("--methods", f"unknown {unknown}; choose from {','.join(METHODS)}")
    return names


def check_seed(seed: int | None) -> int | None:
    """`--seed` must be a seed every trial's `seed + k` can use."""
    if seed is not None and not 0 <= seed <= MAX_SEED - MAX_TRIALS:
        raise ConfigError("--seed", f"{seed!r} must be within 0..{MAX_SEED - MAX_TRIALS}")
    return seed


def add_executor(parser: argparse.ArgumentParser) -> None:
    """`--jobs J`, `--executor local|ray`, `--ray-address ADDR`."""
    parser.add_argument(
        "--jobs",
        type=int,
        metavar="J",
        help="trials at once (default: this machine's cores; 1: one after another, here)",
    )
    parser.add_argument(
        "--executor",
        choices=KINDS,
        default="local",
        help="local processes, or Ray tasks (pip install -e '.[ray]')",
    )
    parser.add_argument(
        "--ray-address",
        metavar="ADDR",
        help="an existing Ray cluster (default with --executor ray: a local one, started here)",
    )


def check_executor(args: argparse.Namespace) -> None:
    """The executor options' mistakes, before any work (`executor_from` makes it later)."""
    check_options(args.executor, args.jobs, args.ray_address)


def executor_from(args: argparse.Namespace) -> Executor:
    return make_executor(args.executor, args.jobs, args.ray_address)


def add_robots(parser: argparse.ArgumentParser) -> None:
    """`--robots N`: the size of a team scenario (`team`), 2 … 16."""
    parser.add_argument(
        "--robots", type=int, metavar="N", help="team size of a team scenario (2..16; e.g. team)"
    )
