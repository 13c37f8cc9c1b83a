"""The link interface DCL and the deployed CCL talk through, and `DirectLink`, their default.

Any object with these two methods is a link (`dcl_hil.link.InMemoryLink`, the bench's seeded
model of impaired WiFi, and `ZenohLink` have them too):

    send(src: int, dst: int, payload: bytes, t: float) -> None
    deliver(now: float) -> list[tuple[float, int, int, bytes]]   # (t_arrival, src, dst, payload)

`deliver(now)` hands over, in arrival order, every message that has arrived by `now` and not been
delivered yet. DCL calls it after every event and again while it returns messages, so a
zero-latency link completes a whole exchange at the measurement time.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable


class DirectLink:
    """Two filters in one process wired directly: perfect by default, optionally a fixed
    `latency` [s] and a deterministic `drop(src, dst, payload, t)` rule (protocol tests).

    Not a model of a radio (that is `dcl_hil.link.InMemoryLink`, which the estimator does not
    import: `link/` sits above the estimator, as DESIGN.md draws it)."""

    def __init__(
        self,
        latency: float = 0.0,
        drop: Callable[[int, int, bytes, float], bool] | None = None,
    ) -> None:
        self.latency = latency
        self.drop = drop
        self._queue: list[tuple[float, int, int, int, bytes]] = []
        self._n = 0
        self.sent_messages = 0
        self.sent_bytes = 0
        self.dropped = 0

    def send(self, src: int, dst: int, payload: bytes, t: float) -> None:
        self.sent_messages += 1
        self.sent_bytes += len(payload)
        if self.drop is not None and self.drop(src, dst, payload, t):
            self.dropped += 1
            return
        heapq.heappush(self._queue, (t + self.latency, self._n, src, dst, payload))
        self._n += 1

    def deliver(self, now: float) -> list[tuple[float, int, int, bytes]]:
        out = []
        while self._queue and self._queue[0][0] <= now:
            t_arrival, _, src, dst, payload = heapq.heappop(self._queue)
            out.append((t_arrival, src, dst, payload))
        return out
