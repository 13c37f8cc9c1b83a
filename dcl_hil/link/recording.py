"""A pass-through `Link` that keeps every offered message, for the bag's /link topics."""

from __future__ import annotations

from typing import Any

from dcl_hil.link.memory import Delivery


class RecordingLink:
    """Wraps any link; `sent` holds (t, src, dst, payload) in send order, delivered or not."""

    def __init__(self, inner: Any) -> None:  # any object with the Link interface
        self.inner = inner
        self.sent: list[tuple[float, int, int, bytes]] = []

    def send(self, src: int, dst: int, payload: bytes, t: float) -> None:
        self.sent.append((t, src, dst, bytes(payload)))
        self.inner.send(src, dst, payload, t)

    def deliver(self, now: float) -> list[Delivery]:
        return self.inner.deliver(now)

    def __getattr__(self, name: str) -> Any:  # stats, next_arrival, close … of the wrapped link
        return getattr(self.inner, name)
