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

With `initial_frames="unknown"` the unknown-frames variants (`experiment.unknown_frames`) run
beside them on the same events; they land in `TrialResult.frames`, apart from the known rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dcl_hil.estimator import DEPLOYED, create
from dcl_hil.estimator.events import Event
from dcl_hil.eval.replay import Replay
from dcl_hil.eval.trajectory import Trajectory
from dcl_hil.experiment.trial import TrialRecord
from dcl_hil.experiment.unknown_frames import FramedEvaluation, FramedRun
from dcl_hil.link import InMemoryLink, LinkConfig
from dcl_hil.node_config import filter_config, initial_beliefs
from dcl_hil.scenario import Scenario

LINKED_METHODS = frozenset({"DCL", "DCL-LM"})
FLUSH_AFTER = 10.0  # s after the last grid time by which messages still in flight have landed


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
    frames: dict[str, FramedRun] = field(default_factory=dict)  # --initial-frames unknown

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


class Evaluation:
    """Every method of a run fed one trial's events as they become final, in stamp order.

    `evaluate` feeds a whole recorded trial at once; `experiment.pipeline` feeds it while the
    bench is still running. Both produce the same `MethodRun`s.
    """

    def __init__(
        self,
        scenario: Scenario,
        trial: int,
        methods: Sequence[str],
        link: LinkConfig,
        link_seed: int = 0,
        ccl_late: str = "drop",
        *,
        initial_frames: str = "known",
        frames_seed: int = 0,
    ) -> None:
        self._framed = None
        if initial_frames == "unknown":
            self._framed = FramedEvaluation(scenario, trial, frames_seed, methods, link, link_seed)
        self.frames: dict[str, FramedRun] = {}
        config = filter_config(scenario)
        initial = initial_beliefs(scenario, trial)
        self._runs: dict[str, tuple[Replay, InMemoryLink | None]] = {}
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
            self._runs[name] = (Replay(method), channel)

    def add_times(self, times: Sequence[float]) -> None:
        """Extend the evaluation grid (before any event later than these times is fed)."""
        for run, _ in self._runs.values():
            run.add_times(times)
        if self._framed is not None:
            self._framed.add_times(times)

    def feed(self, events: Sequence[Event]) -> None:
        """Events in stamp order, after every event fed before."""
        for run, _ in self._runs.values():
            run.feed(events)
        if self._framed is not None:
            self._framed.feed(events)

    def finish(self, end: float) -> dict[str, MethodRun]:
        """Sample the rest of the grid, let in-flight messages land by `end`, and report
        (the unknown-frames runs, if any, go to `self.frames`)."""
        if self._framed is not None:
            self.frames = self._framed.finish(end)
        runs = {}
        for name, (run, channel) in self._runs.items():
            estimates = run.finish()
            method = run.method
            if hasattr(method, "flush"):
                method.flush(end)
            runs[name] = MethodRun(
                estimates,
                method.accounting.as_dict(),
                method.comm_stats(),
                channel.stats.as_dict() if channel is not None else {},
            )
        return runs


def evaluate(
    record: TrialRecord,
    methods: Sequence[str],
    link: LinkConfig,
    link_seed: int = 0,
    ccl_late: str = "drop",
    initial_frames: str = "known",
) -> TrialResult:
    """Replay `methods` on `record`; estimates are sampled on the 10 Hz ground-truth grid."""
    eval_times = next(iter(record.truth.values()))[:, 0]
    run = Evaluation(
        record.scenario, record.trial, methods, link, link_seed, ccl_late,
        initial_frames=initial_frames, frames_seed=record.seed,
    )  # fmt: skip
    run.add_times(eval_times)
    run.feed(record.events)
    runs = run.finish(float(eval_times[-1]) + FLUSH_AFTER)
    return TrialResult(record, eval_times, runs, run.frames)
