"""`dcl-hil mrclam DIR`: run the estimators on a UTIAS MRCLAM sub-dataset, write metrics JSON;
or, with `--fit-noise FILE`, fit the noise model of the dataset and save it for `--noise FILE`."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import sys

from tqdm import tqdm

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
    p.add_argument("--noise", default="reference", metavar="reference|calibrated|holdout|FILE",
                   help="reference protocol; noise fitted against ground truth on all the data; "
                        "fitted on the first half and scored on the second; or a model saved "
                        "by --fit-noise")  # fmt: skip
    p.add_argument("--fit-noise", metavar="FILE",
                   help="fit the noise model on DIR (all of it, or its first half with "
                        "--fit-span first-half), write it to FILE (YAML) and stop")  # fmt: skip
    p.add_argument("--fit-span", choices=["all", "first-half"], default="all",
                   help="the part of the span --fit-noise fits on")  # fmt: skip
    p.add_argument("--score", choices=["all", "second-half"], default="all",
                   help="score the whole span or only its second half (--noise holdout always "
                        "scores the second half; with a model fitted by --fit-span first-half "
                        "this gives the holdout figures again)")  # fmt: skip
    p.add_argument("--eval-dt", type=float, default=0.1, help="evaluation grid step [s]")
    p.add_argument("--quiet", action="store_true", help="no progress bars on stderr")
    p.set_defaults(func=run)


def _json_path(text: str | None, option: str) -> pathlib.Path | None:
    """An output FILE option, checked before the work: a file in a writable folder that exists."""
    if text is None:
        return None
    path = pathlib.Path(text)
    folder = path.parent
    if path.is_dir():
        raise ConfigError(option, f"{text!r} is a folder; give a file name")
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(
            option, f"cannot write {text!r}: {str(folder)!r} is not a writable folder"
        )
    return path


def _noise(text: str):
    """`--noise`: a built-in name, or a saved model file (checked before any work)."""
    from dcl_hil.eval import noise_model
    from dcl_hil.eval.mrclam_experiment import NOISE_MODELS

    if text in NOISE_MODELS:
        return text
    if not pathlib.Path(text).is_file():
        raise ConfigError("--noise", f"{text!r} is neither one of {list(NOISE_MODELS)} nor a file")
    return noise_model.load(text)


def _fit(args: argparse.Namespace) -> int:
    """`--fit-noise FILE`: fit on DIR, write the model, print what it holds."""
    from dcl_hil.datasets import mrclam
    from dcl_hil.eval import noise_model
    from dcl_hil.eval.mrclam_calibration import fit

    path = _json_path(args.fit_noise, "--fit-noise")
    try:
        data = mrclam.load(args.directory)
    except mrclam.DatasetError as exc:
        raise ConfigError("DIR", str(exc)) from exc
    t0, t1 = data.common_span
    model = fit(data, t0, t0 + 0.5 * (t1 - t0) if args.fit_span == "first-half" else t1)
    try:
        noise_model.dump(model, path)
    except OSError as exc:
        raise OutputWriteError(f"could not write {path} ({exc.strerror})") from None
    print(
        f"{'kind':9s} {'n':>6s} {'outliers':>8s} {'σ_r(1 m)':>9s} {'σ_r(5 m)':>9s} "
        f"{'σ_b(3 m)':>9s} {'ρ₁ range':>9s} {'ρ₁ bear.':>9s} {'ρ̂ r, b at the longest lag':>26s}"
    )
    for kind, k in model.kinds.items():
        tail = "none measured"  # too few pairs of measurements at any lag
        if k.corr_lags_s:
            tail = f"{k.corr_range[-1]:.2f}, {k.corr_bearing[-1]:.2f} at {k.corr_lags_s[-1]:.1f} s"
        print(
            f"{kind:9s} {k.count:6d} {k.outliers:8d} {k.raw_sigmas(1.0)[0]:9.3f} "
            f"{k.raw_sigmas(5.0)[0]:9.3f} {k.raw_sigmas(3.0)[1]:9.4f} {k.rho_range:9.2f} "
            f"{k.rho_bearing:9.2f} {tail:>26s}"
        )
    if model.odometry is not None:
        o = model.odometry
        print(
            f"odometry: σ_v {o.sigma_v:.3f} m/s/√Hz, σ_ω {o.sigma_w:.3f} rad/s/√Hz at rest, "
            f"+{o.var_v_per_m:.2g} m²/m, +{o.var_v_per_rad:.2g} m²/rad, "
            f"+{o.var_w_per_m:.2g} rad²/m, +{o.var_w_per_rad:.2g} rad²/rad "
            f"(over {o.horizon_s:g} s); commands lag {o.command_lag_s:.2f} s"
        )
    print(f"camera latency {model.camera_latency_s * 1e3:.0f} ms")
    for n, c in model.cameras.items():
        offset, scale = c.bearing_bias * 1e3, c.bearing_scale
        print(f"camera of robot {n}: bearing error {offset:+.1f} mrad {scale:+.2%}·β")
    span = model.provenance["span_s"]
    print(f"wrote {path} ({noise_model.SCHEMA}, fitted on {span:.0f} s of {data.path.name})")
    return 0


class _Progress:
    """One tqdm bar per method on stderr, counting the events it has consumed."""

    def __init__(self, disable: bool) -> None:
        self.disable, self.bar, self.name = disable, None, None

    def __call__(self, name: str, done: int, total: int) -> None:
        if name != self.name:
            self.close()
            self.name = name
            self.bar = tqdm(total=total, unit="event", desc=f"{name:7s}", disable=self.disable,
                            file=sys.stderr, leave=False)  # fmt: skip
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run(args: argparse.Namespace) -> int:
    from dcl_hil.datasets.mrclam import DatasetError
    from dcl_hil.eval.mrclam_experiment import MrclamProtocol, run_mrclam

    if args.fit_noise is not None:
        return _fit(args)
    lo, hi = EVAL_DT_RANGE
    if not lo <= args.eval_dt <= hi:
        raise ConfigError("--eval-dt", f"{args.eval_dt!r} must be within {lo:g}..{hi:g} s")
    methods = parse_methods(args.methods)
    json_path = _json_path(args.json, "--json")
    noise = _noise(args.noise)
    progress = _Progress(disable=args.quiet)
    with contextlib.ExitStack() as stack:
        stage = stack.enter_context(StagedOutput(args.out)) if args.out else None
        try:
            report = run_mrclam(args.directory, args.regime, methods,
                                MrclamProtocol(eval_dt=args.eval_dt), noise=noise,
                                plot_dir=stage.path / "plots" if stage else None,
                                progress=progress, score=args.score)  # fmt: skip
        except DatasetError as exc:
            raise ConfigError("DIR", str(exc)) from exc
        finally:
            progress.close()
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
