"""`dcl-hil sweep [SCENARIO] --latency … --loss …`: CCL vs DCL over a grid of link impairments."""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

from tqdm import tqdm

from dcl_hil.commands.options import (
    add_executor,
    add_methods,
    add_robots,
    check_executor,
    check_seed,
    executor_from,
    parse_methods,
)
from dcl_hil.commands.run import WriteProgress, resolve_link
from dcl_hil.errors import ConfigError
from dcl_hil.estimator.deployed_ccl import LATE_POLICIES
from dcl_hil.experiment.outdir import StagedOutput
from dcl_hil.scenario import load_scenario

MAX_CELLS = 400  # grid cells: each replays every trial with every method


def _floats(field: str, text: str, lo: float, hi: float) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(field, f"{text!r} is not a comma list of numbers") from None
    bad = [v for v in values if not lo <= v <= hi]
    if not values or bad:
        raise ConfigError(field, f"values must lie in [{lo:g}, {hi:g}], got {text!r}")
    return values


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("sweep", help="CCL and DCL over a grid of link latency and loss")
    p.add_argument("scenario", nargs="?", default="paper-experiment")
    add_robots(p)
    p.add_argument("--latency", default="0,0.05,0.2,0.5", help="seconds, comma list")
    p.add_argument("--loss", default="0,0.1,0.3", help="probabilities, comma list")
    p.add_argument("--trials", type=int, help="the first N trials (default 2, or all if fewer)")
    p.add_argument("--seed", type=int)
    add_methods(p, "CCL,DCL")
    p.add_argument("--link", help="base link preset (default: the scenario's link)")
    p.add_argument("--out", type=Path, help="output dir (default ./results/sweep-<time>)")
    add_executor(p)
    p.add_argument(
        "--ccl-late",
        choices=LATE_POLICIES,
        default="drop",
        help="deployed CCL centre: drop late uploads, or re-process from their time",
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    latencies = _floats("--latency", args.latency, 0.0, 10.0)
    losses = _floats("--loss", args.loss, 0.0, 1.0)
    if len(latencies) * len(losses) > MAX_CELLS:
        raise ConfigError(
            "--latency",
            f"{len(latencies)} latencies × {len(losses)} losses is more than {MAX_CELLS} cells",
        )
    scenario = load_scenario(args.scenario, args.robots)
    methods = parse_methods(args.methods)
    base, _ = resolve_link(args.link, scenario)
    default_trials = min(2, len(scenario.trials))
    trials = scenario.trial_count(default_trials if args.trials is None else args.trials)
    seed = check_seed(args.seed)
    check_executor(args)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = args.out or Path("results") / f"sweep-{scenario.name}-{stamp}"
    with StagedOutput(out) as stage:  # refused here, before any work
        from dcl_hil.experiment import sweep  # PyBullet: only when running

        with (
            executor_from(args) as executor,
            tqdm(total=trials, unit="trial", file=sys.stderr) as bar,
        ):
            result = sweep.sweep(
                scenario, latencies, losses, base=base, methods=methods, trials=trials,
                seed=seed, progress=lambda: bar.update(1), ccl_late=args.ccl_late,
                executor=executor,
            )  # fmt: skip
        stage.commit(sweep.output_writers(result), WriteProgress(disable=False))
    print(sweep.table(result, markdown=False))
    print(f"\nwrote {out}/ (sweep.json, sweep.md, sweep.png)")
    return 0
