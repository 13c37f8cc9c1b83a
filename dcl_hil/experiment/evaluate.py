"""Replay every method on one recorded trial and score it against the ground truth.

Every method gets the same `TrialRecord.events` (decoded from the same bytes) and the same
initial beliefs. Methods that talk over the inter-robot link get their own `InMemoryLink` built
from one `LinkConfig` and one seed, so each sees the same impairment draws:

- DCL, DCL-LM exchange their event-triggered messages over it;
- CCL, CCL-LM run as deployed (`estimator.deployed_ccl`): every robot streams its odometry and
  detections over the link to a central estimator, which suffers the same latency and loss.
  `ccl_late` says what the centre does with an upload older than its filter time: "drop" it
  (counted `late`; data merely out of order are fused against a stale prior) or "reprocess"
  (buffered re-processing from that time). With a perfect link both equal the ideal CCL exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dcl_hil.estimator import create
from dcl_hil.eval.replay import replay
from dcl_hil.eval.trajectory import Trajectory
from dcl_hil.experiment.trial import TrialRecord, filter_config, initial_beliefs
from dcl_hil.link import InMemoryLink, LinkConfig

LINKED_METHODS = frozenset({"DCL", "DCL-LM"})
DEPLOYED = {"CCL": "CCL-DEPLOYED", "CCL-LM": "CCL-LM-DEPLOYED"}


@dataclass
class MethodRun:
    """One method on one trial: estimates on the evaluation grid and its bookkeeping."""

    estimates: dict[int, tuple[np.ndarray, np.ndarray]]  # robot → (x (K,3), P (K,3,3))
    accounting: dict
    comm: dict
    link: dict = field(default_factory=dict)


@dataclass
class TrialResult:
    record: TrialRecord
    eval_times: np.ndarray
    runs: dict[str, MethodRun]

    def truth(self) -> dict[int, np.ndarray]:
        """robot → (K, 3) true poses on the evaluation grid."""
        return {r: rows[:, 1:4] for r, rows in self.record.truth.items()}

    def trajectories(self) -> tuple[dict[int, Trajectory], dict[str, dict[int, Trajectory]]]:
        """Ground truth and every method's estimate as `Trajectory` records (plots, bags)."""
        t = self.eval_times
        truth = {r: Trajectory(t, pose) for r, pose in self.truth().items()}
        estimates = {
            name: {r: Trajectory(t, x, P) for r, (x, P) in run.estimates.items()}
            for name, run in self.runs.items()
        }
        return truth, estimates


def evaluate(
    record: TrialRecord,
    methods: Sequence[str],
    link: LinkConfig,
    link_seed: int = 0,
    ccl_late: str = "drop",
) -> TrialResult:
    """Replay `methods` on `record`; estimates are sampled on the 10 Hz ground-truth grid."""
    scenario = record.scenario
    config = filter_config(scenario)
    initial = initial_beliefs(scenario, record.trial)
    eval_times = next(iter(record.truth.values()))[:, 0]
    runs: dict[str, MethodRun] = {}
    for name in methods:
        options: dict = {}
        channel = None
        registered = name
        if name in LINKED_METHODS or name in DEPLOYED:
            channel = InMemoryLink(link, seed=link_seed)
            options["link"] = channel
        if name in DEPLOYED:
            registered = DEPLOYED[name]
            options["late"] = ccl_late
        method = create(registered, initial, 0.0, config, **options)
        estimates = replay(method, record.events, eval_times)
        if hasattr(method, "flush"):
            method.flush(float(eval_times[-1]) + 10.0)
        runs[name] = MethodRun(
            estimates,
            method.accounting.as_dict(),
            method.comm_stats(),
            channel.stats.as_dict() if channel is not None else {},
        )
    return TrialResult(record, eval_times, runs)
