"""Feed time-ordered events to a method and sample every robot's estimate on an evaluation grid.

The grid is independent of the filter steps (`TeamMethod.estimate` predicts a copy), so the
evaluation times cannot change the estimates.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def replay(
    method, events: Sequence, eval_times: np.ndarray
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """{robot: (x (K×3), P (K×3×3))} at `eval_times` (ascending), after all events with t ≤ it."""
    eval_times = np.asarray(eval_times, dtype=float)
    K = len(eval_times)
    out = {r: (np.zeros((K, 3)), np.zeros((K, 3, 3))) for r in method.robots}
    k = 0
    for ev in events:
        while k < K and eval_times[k] < ev.t:
            _sample(method, out, k, eval_times[k])
            k += 1
        method.process(ev)
    while k < K:
        _sample(method, out, k, eval_times[k])
        k += 1
    return out


def _sample(method, out, k: int, t: float) -> None:
    for r, (xs, Ps) in out.items():
        xs[k], Ps[k] = method.estimate(r, t)
