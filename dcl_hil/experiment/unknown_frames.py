"""`--initial-frames unknown`: the methods that align a team again, on the same recorded events.

With unknown initial frames each robot starts its belief in its own frame (`own_frames`, drawn
from the trial's seed: any heading, an origin anywhere within ±5 m), and the team aligns from
mutual observations (`estimator.framed_dcl`). These runs sit beside the known-frames ones: the
same trial, the same events (one perception, whose association used the observer's own
known-frame belief, so the comparison isolates what the estimator does without the initial
poses), the same link model and seed. Only the relative-only methods have an unknown-frames
variant: landmark updates need the map frame, which no robot knows here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dcl_hil.estimator.events import Event
from dcl_hil.estimator.framed_dcl import FramedDCL
from dcl_hil.estimator.frames import BootstrapConfig, FrameEstimate
from dcl_hil.eval.replay import Replay
from dcl_hil.link import InMemoryLink, LinkConfig
from dcl_hil.node_config import (
    bootstrap_config,
    filter_config,
    frame_beliefs,
    own_frames,
    reference_robot,
)
from dcl_hil.scenario import Scenario

FRAMED_METHODS = ("DCL",)


@dataclass
class FramedRun:
    """One unknown-frames method on one trial.

    `estimates` are in the reference robot's frame where `in_reference` (per robot, per grid
    time) is set, else in the robot's own frame; `frames` (each robot's own frame in the map) is
    for the scoring only.
    """

    estimates: dict[int, tuple[np.ndarray, np.ndarray]]
    in_reference: dict[int, np.ndarray]
    frames: dict[int, np.ndarray]
    reference: int
    aligned_at: dict[int, float | None]
    why: dict[int, str]  # robot → why it never aligned (robots that did are absent)
    fixes: dict[int, int]
    accounting: dict
    comm: dict
    link: dict


def never_aligned(fixes: int, estimate: FrameEstimate | None, config: BootstrapConfig) -> str:
    """Why a robot was never aligned, from its observer's last bootstrap estimate."""
    if fixes == 0 or estimate is None:
        return "no mutual observation"
    if estimate.n_used < config.min_observations and estimate.n_rejected:
        total, why = estimate.n_used + estimate.n_rejected, estimate.reason
        return f"too few consistent fixes, {estimate.n_rejected} of {total} gated out ({why})"
    if estimate.n_used < config.min_observations:
        return f"too few mutual observations ({estimate.reason})"
    if estimate.spread < config.min_spread:
        return f"robot did not move enough between observations ({estimate.reason})"
    if estimate.inconsistent:
        return f"inconsistent fixes, no one transform explains them ({estimate.reason})"
    if estimate.n_rejected:
        n, rejected = estimate.n_used, estimate.n_rejected
        return f"fit too uncertain from {n} fixes, {rejected} gated out ({estimate.reason})"
    return f"fit too uncertain ({estimate.reason})"


class _Tagged:
    """A `FramedDCL` as `Replay` samples it, noting at each sample which robots are aligned."""

    def __init__(self, method: FramedDCL) -> None:
        self.method, self.robots = method, method.robots
        self.in_reference: dict[int, list[bool]] = {r: [] for r in method.robots}

    def process(self, event: Event) -> None:
        self.method.process(event)

    def estimate(self, robot: int, t: float):
        self.in_reference[robot].append(robot in self.method.aligned_at)
        return self.method.estimate(robot, t)


class FramedEvaluation:
    """The unknown-frames methods of one trial, fed like `Evaluation` (grid, then events)."""

    def __init__(
        self,
        scenario: Scenario,
        trial: int,
        seed: int,
        methods: Sequence[str],
        link: LinkConfig,
        link_seed: int,
    ) -> None:
        self.frames = own_frames(scenario, seed)
        self.reference = reference_robot(scenario)
        self.bootstrap = bootstrap_config(scenario)
        initial = frame_beliefs(scenario, trial, self.frames)
        self._runs: dict[str, tuple[Replay, InMemoryLink]] = {}
        for name in methods:
            if name in FRAMED_METHODS:
                channel = InMemoryLink(link, seed=link_seed)
                method = FramedDCL(
                    initial, 0.0, filter_config(scenario), link=channel,
                    reference=self.reference, bootstrap=self.bootstrap,
                )  # fmt: skip
                self._runs[name] = (Replay(_Tagged(method)), channel)

    def add_times(self, times: Sequence[float]) -> None:
        for run, _ in self._runs.values():
            run.add_times(times)

    def feed(self, events: Sequence[Event]) -> None:
        for run, _ in self._runs.values():
            run.feed(events)

    def finish(self, end: float) -> dict[str, FramedRun]:
        out = {}
        for name, (run, channel) in self._runs.items():
            estimates = run.finish()
            tagged: _Tagged = run.method
            method = tagged.method
            method.flush(end)
            robots = sorted(estimates)
            why = {
                r: never_aligned(method.fixes(r), method.alignment(r), self.bootstrap)
                for r in robots
                if r not in method.aligned_at
            }
            out[name] = FramedRun(
                estimates,
                {r: np.array(tagged.in_reference[r], dtype=bool) for r in robots},
                self.frames,
                self.reference,
                {r: method.aligned_at.get(r) for r in robots},
                why,
                {r: method.fixes(r) for r in robots if r != self.reference},
                method.accounting.as_dict(),
                method.comm_stats(),
                channel.stats.as_dict(),
            )
        return out
