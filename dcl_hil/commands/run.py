"""`dcl-hil run [SCENARIO]`: the paper's experiment end to end (see `dcl_hil.experiment.run`)."""

from __future__ import annotations

import argparse
import datetime
import json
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
from dcl_hil.errors import ConfigError
from dcl_hil.estimator.deployed_ccl import LATE_POLICIES
from dcl_hil.experiment.outdir import StagedOutput
from dcl_hil.link import PRESETS, LinkConfig
from dcl_hil.node_config import INITIAL_FRAMES, check_initial_frames
from dcl_hil.scenario import load_scenario


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("run", help="run the paper's experiment through the byte path")
    p.add_argument("scenario", nargs="?", default="paper-experiment", help="name or YAML path")
    add_robots(p)
    p.add_argument(
        "--trials", type=int, help="run the first N of the scenario's trials (default: all)"
    )
    p.add_argument("--seed", type=int, help="base seed (trial k uses seed + k)")
    p.add_argument("--out", type=Path, help="output dir (default ./results/<scenario>-<time>)")
    add_methods(p)
    p.add_argument("--link", help=f"link preset {sorted(PRESETS)} (default: the scenario's link)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON, no table")
    add_executor(p)
    p.add_argument(
        "--serial",
        action="store_true",
        help="never run a trial's estimators in a worker beside its bench (by default they do "
        "when the trials leave a core idle, e.g. --trials 1; same results)",
    )
    p.add_argument(
        "--ccl-late",
        choices=LATE_POLICIES,
        default="drop",
        help="deployed CCL centre: drop late uploads, or re-process from their time",
    )
    p.add_argument(
        "--initial-frames",
        default="known",
        metavar="|".join(INITIAL_FRAMES),
        help="known: initial poses given (the paper's motion capture); unknown: each robot starts "
        "in its own frame and the team aligns from mutual observations (scored beside the known "
        "rows)",
    )
    p.set_defaults(func=main)


def resolve_link(preset: str | None, scenario) -> tuple[LinkConfig, str]:
    if preset is None:
        return LinkConfig.from_scenario(scenario.link), "scenario"
    if preset not in PRESETS:
        raise ConfigError("--link", f"{preset!r} is not one of {sorted(PRESETS)}")
    return PRESETS[preset], preset


class WriteProgress:
    """The second progress bar: which output is being written, one step per output."""

    def __init__(self, disable: bool) -> None:
        self.disable, self.bar = disable, None

    def __call__(self, done: int, total: int, name: str) -> None:
        if self.bar is None:
            self.bar = tqdm(total=total, unit="output", disable=self.disable, file=sys.stderr)
        self.bar.update(done - self.bar.n)
        self.bar.set_description(f"writing {name}" if name else "written")
        if done == total:
            self.bar.close()


def main(args: argparse.Namespace) -> int:
    scenario = load_scenario(
        args.scenario, args.robots
    )  # mistakes first, before importing PyBullet
    methods = parse_methods(args.methods)
    link, link_name = resolve_link(args.link, scenario)
    seed = check_seed(args.seed)
    initial_frames = check_initial_frames(args.initial_frames)
    check_executor(args)
    count = scenario.trial_count(args.trials)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = args.out or Path("results") / f"{scenario.name}-{stamp}"
    with StagedOutput(out) as stage:  # refused here, before any work
        from dcl_hil.experiment.run import run_experiment  # PyBullet: only when running

        with (
            executor_from(args) as executor,
            tqdm(total=count, unit="trial", disable=args.json, file=sys.stderr) as bar,
        ):
            metrics = run_experiment(
                scenario,
                trials=count,
                seed=seed,
                methods=methods,
                link=link,
                link_name=link_name,
                out=stage,
                progress=lambda k: bar.update(1),
                write_progress=WriteProgress(disable=args.json),
                ccl_late=args.ccl_late,
                parallel=not args.serial,
                initial_frames=initial_frames,
                executor=executor,
            )
    if args.json:
        print(json.dumps(metrics, sort_keys=True))
    else:
        from dcl_hil.eval.report import report_text

        print(report_text(metrics))
        print(f"\nwrote {out}/ (metrics.json, table.md, *.png, run/run.mcap, tum/)")
    return 0
