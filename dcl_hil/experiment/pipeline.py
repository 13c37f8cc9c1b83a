"""One trial recorded and scored at once: the bench here, the estimators on the other core.

The hosts' samples flow one way. The device side of each node (drivers → `Scan`, `Odometry`)
runs in lockstep with the world; what is made of the samples (`TeamPerception`: front end,
association, the observer's own filter; then `Evaluation`: every method) never feeds back into
the world — the motors follow the velocity profile — so it can run in a worker process while the
physics steps. The worker applies the same `TeamPerception` and `Evaluation` as `record_trial` +
`evaluate`, to the same samples, in the same order, and `run_trial` returns the same
`TrialResult` (a test compares them).

The methods take events in stamp order, but samples arrive out of it (a scan's detections a
revolution after its first beam, an encoder sample a reply later). An event is final once
`RELEASE_HORIZON` has passed since its stamp; a later arrival raises instead of silently changing
the order. The evaluation grid (the 10 Hz ground-truth times) goes along with the samples.

The worker is forked before the world connects to PyBullet; batches and results cross
`multiprocessing` queues and pipes (pickled, between this process and its own child only).
"""

from __future__ import annotations

import multiprocessing
import traceback
from collections import Counter
from collections.abc import Sequence

from dcl_hil.estimator.perception import ReorderBuffer
from dcl_hil.experiment.evaluate import FLUSH_AFTER, Evaluation, TrialResult
from dcl_hil.experiment.trial import Hosts, TeamPerception, TrialRecord, truth_rows, wire_bytes
from dcl_hil.link import LinkConfig
from dcl_hil.node import NodeOutput
from dcl_hil.scenario import Scenario

RELEASE_HORIZON = 1.0  # s: an event older than this is final (samples arrive ≤ ~0.2 s late)
BATCH_PERIOD = 0.25  # s of simulated time per batch sent to the worker

Tick = tuple[float, list[tuple[int, NodeOutput | None]]]  # None: the node produced nothing
_NOTHING = NodeOutput()


class _Scoring:
    """Perception and every method, fed batches of host-loop ticks as the bench produces them."""

    def __init__(
        self,
        scenario: Scenario,
        trial: int,
        methods: Sequence[str],
        link: LinkConfig,
        link_seed: int,
        ccl_late: str,
        frames: tuple[str, int] = ("known", 0),
    ) -> None:
        self.perception = TeamPerception(scenario, trial)
        self.evaluation = Evaluation(
            scenario, trial, methods, link, link_seed, ccl_late,
            initial_frames=frames[0], frames_seed=frames[1],
        )  # fmt: skip
        self._ordered = ReorderBuffer(RELEASE_HORIZON)
        self._seen = 0  # perception events handed to the reorder buffer
        self._released_until = float("-inf")
        self._last_time = float("nan")

    def take(self, ticks: Sequence[Tick], times: Sequence[float]) -> None:
        for now, outputs in ticks:
            for rid, out in outputs:
                self.perception.consume(rid, out or _NOTHING, now)
        fresh = self.perception.events[self._seen :]
        self._seen = len(self.perception.events)
        late = [e for e in fresh if e.t <= self._released_until]
        if late:
            raise RuntimeError(
                f"{type(late[0]).__name__} stamped {late[0].t:.3f} s arrived after events up to "
                f"{self._released_until:.3f} s were fused: raise RELEASE_HORIZON"
            )
        self._ordered.push(fresh)
        self.evaluation.add_times(times)
        if len(times):
            self._last_time = float(times[-1])
        if ticks:
            self._released_until = ticks[-1][0] - RELEASE_HORIZON
            self.evaluation.feed(self._ordered.release(ticks[-1][0]))

    def finish(self) -> tuple[list, Counter, dict, dict]:
        self.evaluation.feed(self._ordered.release(float("inf")))
        runs = self.evaluation.finish(self._last_time + FLUSH_AFTER)
        events = sorted(self.perception.events, key=lambda e: e.t)
        return events, self.perception.counts(), runs, self.evaluation.frames


def _worker(batches, results, scoring_args: tuple) -> None:
    try:
        scoring = _Scoring(*scoring_args)
        while True:
            kind, ticks, times = batches.get()
            scoring.take(ticks, times)
            if kind == "end":
                results.send(("done", scoring.finish()))
                return
    except Exception:
        results.send(("error", traceback.format_exc()))
    finally:
        results.close()


class _Remote:
    """`_Scoring` in a forked worker process. Batches go through a queue (its feeder thread
    keeps the bench from waiting on a full pipe); the result or a traceback comes back on a pipe."""

    def __init__(self, scoring_args: tuple) -> None:
        context = multiprocessing.get_context("fork")
        self._batches = context.Queue()
        self._results, child = context.Pipe(duplex=False)
        self._process = context.Process(
            target=_worker, args=(self._batches, child, scoring_args), daemon=True
        )
        self._process.start()
        child.close()

    def take(self, ticks: Sequence[Tick], times: Sequence[float]) -> None:
        if self._results.poll():  # the worker only speaks early when it has failed
            self._result()
        self._batches.put(("batch", list(ticks), list(times)))

    def finish_with(self, ticks: Sequence[Tick], times: Sequence[float]):
        self.take(ticks, times)
        self._batches.put(("end", [], []))
        return self._result()

    def _result(self):
        try:
            status, payload = self._results.recv()
        except EOFError:
            raise RuntimeError("the estimator worker died without a result") from None
        if status == "error":
            raise RuntimeError(f"the estimator worker failed:\n{payload}")
        return payload

    def close(self) -> None:
        self._results.close()
        self._batches.cancel_join_thread()  # a dead worker leaves its batches unread
        self._batches.close()
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()


class _Local:
    """`_Scoring` in this process (one core, or no fork)."""

    def __init__(self, scoring_args: tuple) -> None:
        self._scoring = _Scoring(*scoring_args)

    def take(self, ticks: Sequence[Tick], times: Sequence[float]) -> None:
        self._scoring.take(ticks, times)

    def finish_with(self, ticks: Sequence[Tick], times: Sequence[float]):
        self._scoring.take(ticks, times)
        return self._scoring.finish()

    def close(self) -> None:
        pass


def _can_fork() -> bool:
    return "fork" in multiprocessing.get_all_start_methods()


def run_trial(
    scenario: Scenario,
    trial: int,
    methods: Sequence[str],
    link: LinkConfig,
    *,
    seed: int | None = None,
    link_seed: int | None = None,
    ccl_late: str = "drop",
    parallel: bool = True,
    initial_frames: str = "known",
) -> TrialResult:
    """`evaluate(record_trial(scenario, trial, seed), methods, link, link_seed, ccl_late,
    initial_frames)`, with the estimators in a worker process when `parallel` (and fork is
    available). `link_seed` defaults to the trial's seed, as `dcl-hil run` uses."""
    from dcl_hil.emulator.bench import Bench

    trial_seed = scenario.trial(trial).seed if seed is None else seed
    args = (scenario, trial, methods, link, trial_seed if link_seed is None else link_seed,
            ccl_late, (initial_frames, trial_seed))  # fmt: skip
    scoring = _Remote(args) if parallel and _can_fork() else _Local(args)
    try:
        with Bench(scenario, trial=trial, seed=trial_seed) as bench:
            ticks: list[Tick] = []
            sent_times = 0
            next_batch = BATCH_PERIOD

            def sink(rid: int, out: NodeOutput, now: float) -> None:
                if not ticks or ticks[-1][0] != now:
                    ticks.append((now, []))
                ticks[-1][1].append((rid, out if out.odometry or out.scans else None))

            hosts = Hosts(bench, scenario, trial, sink)
            while bench.now < bench.duration - 1e-9:
                bench.step()
                if bench.now >= next_batch:
                    next_batch += BATCH_PERIOD
                    times = bench.ground_truth.times(10.0, sent_times)
                    sent_times += len(times)
                    scoring.take(ticks, times)
                    ticks.clear()
            truth, wire = truth_rows(bench, scenario), wire_bytes(bench)
            eval_times = next(iter(truth.values()))[:, 0]
            events, perception_counts, runs, frames = scoring.finish_with(
                ticks, eval_times[sent_times:]
            )
            hosts.close()
    finally:
        scoring.close()
    counts = hosts.counts()
    counts.update(perception_counts)
    record = TrialRecord(
        scenario, trial, trial_seed, events, truth, hosts.scans, hosts.odometry, counts, wire
    )
    return TrialResult(record, eval_times, runs, frames)
