"""Byte and message accounting of a link, per direction, from the payloads' real lengths."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

DROP_REASONS = ("outage", "queue_full", "burst", "loss")


@dataclass(slots=True)
class DirectionStats:
    """Counters of one direction; every offered message is delivered, dropped or in flight."""

    offered_msgs: int = 0
    offered_bytes: int = 0
    delivered_msgs: int = 0
    delivered_bytes: int = 0
    dropped_msgs: Counter[str] = field(default_factory=Counter)
    dropped_bytes: Counter[str] = field(default_factory=Counter)
    delay_sum_s: float = 0.0
    delay_max_s: float = 0.0

    def offer(self, size: int) -> None:
        self.offered_msgs += 1
        self.offered_bytes += size

    def drop(self, reason: str, size: int) -> None:
        self.dropped_msgs[reason] += 1
        self.dropped_bytes[reason] += size

    def deliver(self, size: int, delay_s: float) -> None:
        self.delivered_msgs += 1
        self.delivered_bytes += size
        self.delay_sum_s += delay_s
        self.delay_max_s = max(self.delay_max_s, delay_s)

    @property
    def in_flight_msgs(self) -> int:
        return self.offered_msgs - self.delivered_msgs - sum(self.dropped_msgs.values())

    def merge(self, other: DirectionStats) -> None:
        self.offered_msgs += other.offered_msgs
        self.offered_bytes += other.offered_bytes
        self.delivered_msgs += other.delivered_msgs
        self.delivered_bytes += other.delivered_bytes
        self.dropped_msgs.update(other.dropped_msgs)
        self.dropped_bytes.update(other.dropped_bytes)
        self.delay_sum_s += other.delay_sum_s
        self.delay_max_s = max(self.delay_max_s, other.delay_max_s)

    def as_dict(self) -> dict[str, Any]:
        return {
            "offered_msgs": self.offered_msgs,
            "offered_bytes": self.offered_bytes,
            "delivered_msgs": self.delivered_msgs,
            "delivered_bytes": self.delivered_bytes,
            "dropped_msgs": {r: self.dropped_msgs[r] for r in DROP_REASONS},
            "dropped_bytes": {r: self.dropped_bytes[r] for r in DROP_REASONS},
            "in_flight_msgs": self.in_flight_msgs,
            "mean_delay_s": self.delay_sum_s / self.delivered_msgs if self.delivered_msgs else None,
            "max_delay_s": self.delay_max_s if self.delivered_msgs else None,
        }


class LinkStats:
    """Counters keyed by direction (src, dst), with team totals."""

    def __init__(self) -> None:
        self.directions: dict[tuple[int, int], DirectionStats] = {}

    def __getitem__(self, direction: tuple[int, int]) -> DirectionStats:
        if direction not in self.directions:
            self.directions[direction] = DirectionStats()
        return self.directions[direction]

    def total(self) -> DirectionStats:
        out = DirectionStats()
        for d in self.directions.values():
            out.merge(d)
        return out

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: totals plus `per_direction` keyed "src->dst"."""
        out = self.total().as_dict()
        out["per_direction"] = {
            f"{s}->{d}": v.as_dict() for (s, d), v in sorted(self.directions.items())
        }
        return out
