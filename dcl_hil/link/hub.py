"""Several endpoints on one link in one process: each receives only its own robots' messages.

A lockstep run hosts every node (and the CCL centre) in one process but must keep them as
separate as processes on a `ZenohLink`: `LinkHub(inner).endpoint(local)` gives a `Link` whose
`deliver(now)` returns only messages addressed to `local`, and every message addressed to
`BROADCAST` (0xFFFF: DCL's third-party rows), once per endpoint. Whichever endpoint polls first
drains the inner link and parks the others' messages until they poll (callers' `now` must not
decrease).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from dcl_hil.estimator.messages import BROADCAST
from dcl_hil.link.memory import Delivery


class LinkHub:
    """Demultiplexes one inner link (anything with `send`/`deliver`) by destination."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self._owner: dict[int, HubEndpoint] = {}
        self.unrouted: list[Delivery] = []  # messages for an id no endpoint hosts

    def endpoint(self, local: Iterable[int], broadcasts: bool = True) -> HubEndpoint:
        """A `Link` for the robots (node ids) in `local`; each id belongs to one endpoint.
        `broadcasts=False`: not handed BROADCAST messages (e.g. a deployed CCL's centre)."""
        ep = HubEndpoint(self, frozenset(int(r) for r in local), broadcasts)
        taken = sorted(r for r in ep.local if r in self._owner)
        if taken:
            raise ValueError(f"robots {taken} already have an endpoint on this hub")
        for r in ep.local:
            self._owner[r] = ep
        return ep

    def _drain(self, now: float) -> None:
        for delivery in self.inner.deliver(now):
            if delivery[2] == BROADCAST:
                for ep in dict.fromkeys(self._owner.values()):
                    if ep.broadcasts:
                        ep.parked.append(delivery)
                continue
            owner = self._owner.get(delivery[2])
            (self.unrouted if owner is None else owner.parked).append(delivery)

    def __getattr__(self, name: str) -> Any:  # stats, next_arrival … of the inner link
        return getattr(self.inner, name)


class HubEndpoint:
    """One node's view of a `LinkHub`."""

    def __init__(self, hub: LinkHub, local: frozenset[int], broadcasts: bool = True) -> None:
        self.hub = hub
        self.local = local
        self.broadcasts = broadcasts
        self.parked: list[Delivery] = []  # arrived, in the inner link's order

    def send(self, src: int, dst: int, payload: bytes, t: float) -> None:
        self.hub.inner.send(src, dst, payload, t)

    def deliver(self, now: float) -> list[Delivery]:
        self.hub._drain(now)
        out, self.parked = self.parked, []
        return out
