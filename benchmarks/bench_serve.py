"""Served-device robustness: one soak of `tests/serve_abuse.py` (a lidar and an MD49 server in
subprocesses, abusive connections of every kind between well-behaved clients of every endpoint).

- `serve_abuse_connections_survived`: abusive connections the soak's servers outlived, counted
  only if both servers survived, exited 0 on SIGTERM and every well-behaved client was answered
  correctly (else 0). Target ≥ 1000.
- `serve_abuse_rss_growth_mb`: the larger server RSS growth over the soak (target ≤ 5 MB).
- `serve_abuse_good_clients`: well-behaved clients answered correctly between the abuse.
"""

from __future__ import annotations

import pathlib
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))

from serve_abuse import soak

DURATION_S = 45.0


def run() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        result = soak(pathlib.Path(tmp), DURATION_S, batch_s=4.0)
    ok = not result.deaths and not result.failures and set(result.exit_codes.values()) == {0}
    return {
        "serve_abuse_connections_survived": float(result.abusive_total if ok else 0),
        "serve_abuse_rss_growth_mb": max(result.rss_growth.values(), default=float("nan")) / 2**20,
        "serve_abuse_good_clients": float(result.good),
    }
