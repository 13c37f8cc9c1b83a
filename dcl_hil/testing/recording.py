"""`Recording`: a device wrapped so a test can see what it sent, with times.

Placed between a mock and its fault layer it records what the device sent (the ground truth);
placed after the fault layer, what the line or bus carried. It wraps anything with `transmit(t)`:
a serial mock (chunks of (ready time, bytes), counted in bytes) or a CAN node (`can.Message`s,
counted one each). The log is bounded (`limit` units, oldest first out, counted in `dropped`), so
a device served for hours stays small.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from typing import Any

DEFAULT_LIMIT = 16 << 20  # bytes (serial) or frames (CAN) kept per recording


def serial_entry(chunk: tuple[float, bytes]) -> tuple[float, int]:
    """(time, size) of a serial chunk."""
    return chunk[0], len(chunk[1])


def frame_entry(msg: Any) -> tuple[float, int]:
    """(time, size) of a CAN frame: its timestamp, one unit."""
    return msg.timestamp, 1


class Recording:
    """`inner` with every item its `transmit` returns kept (see the module docstring).

    The rest of `inner`'s face (fault hooks, `present`, `set_dtr`, the mock's state) passes through.
    """

    def __init__(
        self,
        inner: Any,
        limit: int = DEFAULT_LIMIT,
        entry: Callable[[Any], tuple[float, int]] = serial_entry,
    ) -> None:
        self.inner = inner
        self.limit = limit
        self.kept = 0
        self.dropped = 0
        self._entry = entry
        self._items: collections.deque[tuple[float, int, Any]] = collections.deque()
        self._lock = threading.Lock()

    def transmit(self, t: float) -> list:
        items = self.inner.transmit(t)
        if items:
            with self._lock:
                for item in items:
                    when, size = self._entry(item)
                    self._items.append((when, size, item))
                    self.kept += size
                while self.kept > self.limit:
                    _, size, _ = self._items.popleft()
                    self.kept -= size
                    self.dropped += size
        return items

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)  # baudrate, receive, set_dtr, fault hooks, `present`, …

    def chunks(self, since: float = float("-inf"), until: float = float("inf")) -> list:
        """The items sent at times in [since, until] (serial: (t, bytes); CAN: messages)."""
        with self._lock:
            return [item for when, _, item in self._items if since <= when <= until]

    def data(self, since: float = float("-inf"), until: float = float("inf")) -> bytes:
        """A serial recording's bytes readied in [since, until], joined."""
        return b"".join(d for _, d in self.chunks(since, until))
