"""Run every benchmark of the project and write their figures as JSON.

    python benchmarks/run.py --json bench.json [--only lidar,encoders]

Each `benchmarks/bench_<name>.py` exposes `run() -> dict[str, float]`. Every figure is a ratio or
rate measured side by side in this one run, so a noisy shared machine slows both sides alike.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent


def discover() -> list[str]:
    return sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="FILE", help="write {figure: value} here")
    parser.add_argument("--only", metavar="NAMES", help=f"comma list of {discover()}")
    args = parser.parse_args(argv)
    names = args.only.split(",") if args.only else discover()
    unknown = sorted(set(names) - set(discover()))
    if unknown:
        parser.error(f"--only: unknown benchmark(s) {unknown}; choose from {discover()}")
    sys.path.insert(0, str(HERE.parent))
    figures: dict[str, float] = {}
    for name in names:
        started = time.perf_counter()
        results = importlib.import_module(f"benchmarks.bench_{name}").run()
        for key, value in results.items():
            print(f"{key:50s} {value:14.4g}")
        figures.update(results)
        print(f"# {name}: {time.perf_counter() - started:.1f} s", file=sys.stderr)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(figures, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
