"""`dcl-hil run [SCENARIO]`: the paper's experiment end to end (see `dcl_hil.experiment.run`)."""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

from tqdm import tqdm

from dcl_hil.errors import ConfigError
from dcl_hil.estimator import METHODS
from dcl_hil.estimator.deployed_ccl import LATE_POLICIES
from dcl_hil.link import PRESETS, LinkConfig
from dcl_hil.scenario import load_scenario


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("run", help="run the paper's experiment through the byte path")
    p.add_argument("scenario", nargs="?", default="paper-experiment", help="name or YAML path")
    p.add_argument("--trials", type=int, help="number of trials (default: the scenario's)")
    p.add_argument("--seed", type=int, help="base seed (trial k uses seed + k)")
    p.add_argument("--out", type=Path, help="output dir (default ./results/<scenario>-<time>)")
    p.add_argument("--methods", help=f"comma list of {','.join(METHODS)} (default: all)")
    p.add_argument("--link", help=f"link preset {sorted(PRESETS)} (default: the scenario's link)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON, no table")
    p.add_argument(
        "--serial",
        action="store_true",
        help="run the estimators in this process, not in a worker beside the bench (same results)",
    )
    p.add_argument(
        "--ccl-late",
        choices=LATE_POLICIES,
        default="drop",
        help="deployed CCL centre: drop late uploads, or re-process from their time",
    )
    p.set_defaults(func=main)


def parse_methods(text: str | None) -> tuple[str, ...]:
    if not text:
        return tuple(METHODS)
    names = tuple(m.strip().upper() for m in text.split(",") if m.strip())
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        raise ConfigError("--methods", f"unknown {unknown}; choose from {','.join(METHODS)}")
    return names


def resolve_link(preset: str | None, scenario) -> tuple[LinkConfig, str]:
    if preset is None:
        return LinkConfig.from_scenario(scenario.link), "scenario"
    if preset not in PRESETS:
        raise ConfigError("--link", f"{preset!r} is not one of {sorted(PRESETS)}")
    return PRESETS[preset], preset


def main(args: argparse.Namespace) -> int:
    from dcl_hil.eval.report import report_text
    from dcl_hil.experiment.run import run_experiment  # PyBullet: only when running

    if args.trials is not None and args.trials < 1:
        raise ConfigError("--trials", f"{args.trials!r} must be ≥ 1")
    scenario = load_scenario(args.scenario)
    methods = parse_methods(args.methods)
    link, link_name = resolve_link(args.link, scenario)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = args.out or Path("results") / f"{scenario.name}-{stamp}"
    if out.exists() and any(out.iterdir()):
        raise ConfigError("--out", f"{str(out)!r} exists and is not empty; choose another")
    count = scenario.protocol.trials if args.trials is None else args.trials
    with tqdm(total=count, unit="trial", disable=args.json, file=sys.stderr) as bar:
        metrics = run_experiment(
            scenario,
            trials=count,
            seed=args.seed,
            methods=methods,
            link=link,
            link_name=link_name,
            out=out,
            progress=lambda k: bar.update(1),
            ccl_late=args.ccl_late,
            parallel=not args.serial,
        )
    if args.json:
        print(json.dumps(metrics, sort_keys=True))
    else:
        print(report_text(metrics))
        print(f"\nwrote {out}/ (metrics.json, table.md, *.png, run/run.mcap, tum/)")
    return 0
