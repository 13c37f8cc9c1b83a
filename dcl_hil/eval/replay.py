"""Feed time-ordered events to a method and sample every robot's estimate on an evaluation grid.

The grid is independent of the filter steps (`TeamMethod.estimate` predicts a copy), so the
evaluation times cannot change the estimates. `Replay` takes the events and the grid in pieces,
as a trial produces them; `replay` is the whole-trial call.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np


class Replay:
    """One method fed a time-ordered event stream, sampled at each grid time before the first
    event after it. Grid times must arrive before any event later than them."""

    def __init__(self, method) -> None:
        self.method = method
        self._times: list[float] = []
        self._sampled = 0
        self._samples: dict[int, tuple[list, list]] = {r: ([], []) for r in method.robots}

    def add_times(self, times: Iterable[float]) -> None:
        self._times.extend(float(t) for t in times)

    def feed(self, events: Iterable) -> None:
        for ev in events:
            self._sample_until(ev.t)
            self.method.process(ev)

    def finish(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """{robot: (x (K×3), P (K×3×3))} at every grid time given."""
        self._sample_until(np.inf)
        return {
            r: (np.reshape(xs, (-1, 3)), np.reshape(Ps, (-1, 3, 3)))
            for r, (xs, Ps) in self._samples.items()
        }

    def _sample_until(self, t: float) -> None:
        """Sample every grid time before `t` not sampled yet."""
        while self._sampled < len(self._times) and self._times[self._sampled] < t:
            for r, (xs, Ps) in self._samples.items():
                x, P = self.method.estimate(r, self._times[self._sampled])
                xs.append(np.array(x, dtype=float))  # a copy: never a view of filter state
                Ps.append(np.array(P, dtype=float))
            self._sampled += 1


def replay(
    method, events: Sequence, eval_times: np.ndarray
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """{robot: (x (K×3), P (K×3×3))} at `eval_times` (ascending), after all events with t ≤ it."""
    run = Replay(method)
    run.add_times(np.asarray(eval_times, dtype=float))
    run.feed(events)
    return run.finish()
