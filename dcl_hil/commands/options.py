"""Command-line options several commands share, so each is spelled and checked one way.

`--methods` is one comma list everywhere (`run`, `sweep`, `mrclam`): `--methods DCL,CCL`,
case-insensitive, spaces around the commas allowed.
"""

from __future__ import annotations

import argparse

from dcl_hil.errors import ConfigError
from dcl_hil.estimator import METHODS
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


def add_robots(parser: argparse.ArgumentParser) -> None:
    """`--robots N`: the size of a team scenario (`team`), 2 … 16."""
    parser.add_argument(
        "--robots", type=int, metavar="N", help="team size of a team scenario (2..16; e.g. team)"
    )
