"""The inter-robot link: the only way robots (and the CCL centre) exchange bytes.

`Link` is duck-typed: `send(src, dst, payload, t)` offers bytes; `deliver(now)` returns what
arrived by `now` as (arrival time, src, dst, payload) in arrival order. `InMemoryLink` runs the
seeded WiFi model on a caller-supplied clock (lockstep); `ZenohLink` carries the same bytes between
processes over Zenoh in real time, optionally with the same model layered on top. `LinkHub` splits
one link into per-node endpoints when several nodes share a process (lockstep).
"""

from __future__ import annotations

from typing import Protocol

from dcl_hil.link.config import PRESETS, BurstLoss, LinkConfig, link_config, preset
from dcl_hil.link.hub import HubEndpoint, LinkHub
from dcl_hil.link.memory import Delivery, InMemoryLink
from dcl_hil.link.recording import RecordingLink
from dcl_hil.link.stats import DROP_REASONS, DirectionStats, LinkStats


class Link(Protocol):
    """What estimators and nodes need from a link."""

    def send(self, src: int, dst: int, payload: bytes, t: float) -> None: ...

    def deliver(self, now: float) -> list[Delivery]: ...


__all__ = [
    "DROP_REASONS",
    "PRESETS",
    "BurstLoss",
    "Delivery",
    "DirectionStats",
    "HubEndpoint",
    "InMemoryLink",
    "Link",
    "LinkConfig",
    "LinkHub",
    "LinkStats",
    "RecordingLink",
    "link_config",
    "preset",
]
