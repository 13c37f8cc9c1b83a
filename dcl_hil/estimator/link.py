"""The link interface DCL talks through, and an in-memory implementation for tests.

Any object with these two methods is a link (the impaired WiFi link of the bench has them too):

    send(src: int, dst: int, payload: bytes, t: float) -> None
    deliver(now: float) -> list[tuple[float, int, int, bytes]]   # (t_arrival, src, dst, payload)

`deliver(now)` hands over, in arrival order, every message that has arrived by `now` and not been
delivered yet. DCL calls it after every event and again while it returns messages, so a
zero-latency link completes a whole exchange at the measurement time.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable


class InMemoryLink:
    """Perfect by default; optional fixed `latency` [s] and a `drop(src, dst, payload, t)` rule."""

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
