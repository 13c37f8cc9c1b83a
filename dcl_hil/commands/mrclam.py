"""`dcl-hil mrclam DIR`: run the estimators on a UTIAS MRCLAM sub-dataset, write metrics JSON."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib

from dcl_hil.commands.options import add_methods, parse_methods
from dcl_hil.errors import ConfigError
from dcl_hil.experiment.outdir import OutputWriteError, StagedOutput

EVAL_DT_RANGE = (0.01, 60.0)  # s: finer than the 100 Hz ground truth means nothing


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("mrclam", help="run DR/SL/CCL/DCL/-LM/NAIVE on a MRCLAM dataset")
    p.add_argument("directory", metavar="DIR", help="an MRCLAM_DatasetN folder (.dat or .dat.gz)")
    p.add_argument("--regime", choices=["full", "blind"], default="full",
                   help="blind: only robots 1 and 2 use landmarks")  # fmt: skip
    add_methods(p)
    p.add_argument("--out", metavar="OUTDIR", help="write metrics.json and plots/ here")
    p.add_argument("--json", metavar="FILE", help="write the metrics JSON to FILE")
    p.add_argument("--noise", choices=["reference", "calibrated", "holdout"], default="reference",
                   help="reference protocol; R calibrated against ground truth on all the data; "
                        "or calibrated on the first half and scored on the second")  # fmt: skip
    p.add_argument("--eval-dt", type=float, default=0.1, help="evaluation grid step [s]")
    p.set_defaults(func=run)


def _json_path(text: str | None) -> pathlib.Path | None:
    """`--json FILE`, checked before the work: a file in a writable folder that exists."""
    if text is None:
        return None
    path = pathlib.Path(text)
    folder = path.parent
    if path.is_dir():
        raise ConfigError("--json", f"{text!r} is a folder; give a file name")
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(
            "--json", f"cannot write {text!r}: {str(folder)!r} is not a writable folder"
        )
    return path


def run(args: argparse.Namespace) -> int:
    from dcl_hil.datasets.mrclam import DatasetError
    from dcl_hil.eval.mrclam_experiment import MrclamProtocol, run_mrclam

    lo, hi = EVAL_DT_RANGE
    if not lo <= args.eval_dt <= hi:
        raise ConfigError("--eval-dt", f"{args.eval_dt!r} must be within {lo:g}..{hi:g} s")
    methods = parse_methods(args.methods)
    json_path = _json_path(args.json)
    with contextlib.ExitStack() as stack:
        stage = stack.enter_context(StagedOutput(args.out)) if args.out else None
        try:
            report = run_mrclam(args.directory, args.regime, methods,
                                MrclamProtocol(eval_dt=args.eval_dt), noise=args.noise,
                                plot_dir=stage.path / "plots" if stage else None)  # fmt: skip
        except DatasetError as exc:
            raise ConfigError("DIR", str(exc)) from exc
        text = json.dumps(report, indent=2, sort_keys=True) + "\n"
        if stage is not None:
            stage.commit([("metrics.json", lambda d: (d / "metrics.json").write_text(text))])
    print(f"{'method':8s} {'team rmse_pos [m]':>18s} {'rmse_theta':>11s} {'mean NEES':>10s}")
    for name, m in report["methods"].items():
        team = m["team"]
        print(f"{name:8s} {team['rmse_pos']:18.3f} {team['rmse_theta']:11.3f} "
              f"{team['mean_nees']:10.2f}")  # fmt: skip
    if json_path is not None:
        try:
            json_path.write_text(text)
        except OSError as exc:
            where = f"; the same JSON is in {args.out}/metrics.json" if args.out else ""
            raise OutputWriteError(f"could not write {json_path} ({exc.strerror}){where}") from None
    return 0
