"""`dcl-hil mrclam DIR`: run the estimators on a UTIAS MRCLAM sub-dataset, write metrics JSON."""

from __future__ import annotations

import argparse
import json
import pathlib

from dcl_hil.errors import ConfigError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("mrclam", help="run DR/SL/CCL/DCL/-LM/NAIVE on a MRCLAM dataset")
    p.add_argument("directory", metavar="DIR", help="an MRCLAM_DatasetN folder (.dat or .dat.gz)")
    p.add_argument("--regime", choices=["full", "blind"], default="full",
                   help="blind: only robots 1 and 2 use landmarks")  # fmt: skip
    p.add_argument("--methods", nargs="+", metavar="NAME", help="default: all seven")
    p.add_argument("--out", metavar="OUTDIR", help="write metrics.json and plots/ here")
    p.add_argument("--json", metavar="FILE", help="write the metrics JSON to FILE")
    p.add_argument("--noise", choices=["reference", "calibrated", "holdout"], default="reference",
                   help="reference protocol; R calibrated against ground truth on all the data; "
                        "or calibrated on the first half and scored on the second")  # fmt: skip
    p.add_argument("--eval-dt", type=float, default=0.1, help="evaluation grid step [s]")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dcl_hil.datasets.mrclam import DatasetError
    from dcl_hil.eval.mrclam_experiment import MrclamProtocol, run_mrclam

    if not args.eval_dt > 0:
        raise ConfigError("--eval-dt", f"{args.eval_dt!r} must be > 0")
    plot_dir = pathlib.Path(args.out) / "plots" if args.out else None
    try:
        report = run_mrclam(args.directory, args.regime, args.methods,
                            MrclamProtocol(eval_dt=args.eval_dt), noise=args.noise,
                            plot_dir=plot_dir)  # fmt: skip
    except DatasetError as exc:
        raise ConfigError("DIR", str(exc)) from exc
    text = json.dumps(report, indent=2, sort_keys=True)
    if args.json:
        pathlib.Path(args.json).write_text(text + "\n")
    if args.out:
        out = pathlib.Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(text + "\n")
    print(f"{'method':8s} {'team rmse_pos [m]':>18s} {'rmse_theta':>11s} {'mean NEES':>10s}")
    for name, m in report["methods"].items():
        team = m["team"]
        print(f"{name:8s} {team['rmse_pos']:18.3f} {team['rmse_theta']:11.3f} "
              f"{team['mean_nees']:10.2f}")  # fmt: skip
    return 0
