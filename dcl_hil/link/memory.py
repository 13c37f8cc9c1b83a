"""In-memory inter-robot link with a seeded model of intermittent WiFi.

What happens to one message sent at time t from src to dst, in this order:

1. outage: if t falls in a configured [start, end) interval, it is dropped ("outage");
2. bandwidth: it waits for the direction's channel to be free and occupies it for
   8·(len + overhead_bytes)/bandwidth_bps seconds; if the bytes already waiting exceed
   `queue_bytes` it is dropped instead ("queue_full"). A lost message still used its air time;
3. loss: the pair's Gilbert–Elliott chain is advanced to t; in the bad state it is lost with
   `loss_in_burst` ("burst"), otherwise (or if it survived) with the independent `loss` ("loss");
4. delay: it arrives at end of serialization + max(0, latency_s + jitter_s·N(0, 1)); unless
   `reorder` is on, never before the previous message of the same direction (FIFO, as a WiFi MAC
   with retries delivers).

All randomness comes from one `numpy.random.Generator(seed)`, drawn in send order, so a run is
reproducible for a seed. Clock-free: the caller passes the times (simulated in lockstep).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from dcl_hil.link.config import LinkConfig, link_config
from dcl_hil.link.stats import LinkStats

Delivery = tuple[float, int, int, bytes]


class InMemoryLink:
    """The `Link` interface over the impairment model; messages are kept until `deliver(now)`."""

    def __init__(self, config: LinkConfig | str | dict | None = None, *, seed: int = 0) -> None:
        self.config = link_config(config)
        self.stats = LinkStats()
        self._rng = np.random.default_rng(seed)
        self._heap: list[tuple[float, int, float, int, int, bytes]] = []
        self._seq = 0
        self._line_free: dict[tuple[int, int], float] = {}
        self._last_arrival: dict[tuple[int, int], float] = {}
        self._burst: dict[frozenset[int], tuple[bool, int]] = {}

    def send(self, src: int, dst: int, payload: bytes, t: float) -> None:
        """Offer `payload` from robot `src` to robot `dst` at time `t` [s]."""
        if not isinstance(payload, bytes | bytearray | memoryview):
            raise TypeError(f"payload must be bytes, got {type(payload).__name__}")
        if src == dst:
            raise ValueError(f"src and dst are both robot {src!r}")
        payload = bytes(payload)
        cfg, size, direction = self.config, len(payload), (src, dst)
        stats = self.stats[direction]
        stats.offer(size)
        if cfg.in_outage(t):
            stats.drop("outage", size)
            return
        start = t
        if cfg.bandwidth_bps is not None:
            start = max(t, self._line_free.get(direction, -math.inf))
            waiting = (start - t) * cfg.bandwidth_bps / 8.0
            if cfg.queue_bytes is not None and waiting + size > cfg.queue_bytes:
                stats.drop("queue_full", size)
                return
            start += 8.0 * (size + cfg.overhead_bytes) / cfg.bandwidth_bps
            self._line_free[direction] = start
        u_burst, u_loss, z = self._rng.random(), self._rng.random(), self._rng.standard_normal()
        if self._bad(src, dst, t) and u_burst < cfg.burst_loss.loss_in_burst:
            stats.drop("burst", size)
            return
        if u_loss < cfg.loss:
            stats.drop("loss", size)
            return
        arrival = start + max(0.0, cfg.latency_s + cfg.jitter_s * z)
        if not cfg.reorder:
            arrival = max(arrival, self._last_arrival.get(direction, -math.inf))
            self._last_arrival[direction] = arrival
        heapq.heappush(self._heap, (arrival, self._seq, t, src, dst, payload))
        self._seq += 1

    def deliver(self, now: float) -> list[Delivery]:
        """Messages arrived by `now`, as (arrival time, src, dst, payload) in arrival order."""
        out: list[Delivery] = []
        while self._heap and self._heap[0][0] <= now:
            arrival, _, t_sent, src, dst, payload = heapq.heappop(self._heap)
            self.stats[(src, dst)].deliver(len(payload), arrival - t_sent)
            out.append((arrival, src, dst, payload))
        return out

    def next_arrival(self) -> float | None:
        """Arrival time of the earliest message in flight (for a lockstep scheduler)."""
        return self._heap[0][0] if self._heap else None

    @property
    def in_flight(self) -> int:
        return len(self._heap)

    def _bad(self, src: int, dst: int, t: float) -> bool:
        """Advance the pair's Gilbert–Elliott chain to t (closed form over k steps); bad state?"""
        ge = self.config.burst_loss
        if ge is None:
            return False
        pair = frozenset((src, dst))
        if ge.step_s is None:  # per-message chain: one step per message of the pair
            step = self._burst[pair][1] + 1 if pair in self._burst else 0
        else:
            step = math.floor(t / ge.step_s)
        if pair not in self._burst:
            bad = bool(self._rng.random() < ge.stationary_bad)
            self._burst[pair] = (bad, step)
            return bad
        bad, last = self._burst[pair]
        k = step - last
        if k > 0:
            pi = ge.stationary_bad
            p_bad = pi + (float(bad) - pi) * (1.0 - ge.p_enter - ge.p_exit) ** k
            bad = bool(self._rng.random() < p_bad)
            self._burst[pair] = (bad, step)
        return bad
