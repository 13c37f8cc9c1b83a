"""When faults start and end, on the device's clock, and the random numbers each one draws.

A `FaultTimeline` turns a schedule (and faults injected later) into transitions in time order.
The wrappers between a mock and its transport (`serial.FaultySerial`, the CAN node's) ask it for
the transitions due by `t` and apply each one at its own time, so a fault starts where the
schedule says whatever the service rate. Each fault draws from its own generators, seeded from
(seed, its number), and draws one number per byte or frame in stream order: the same bytes come
out however the stream is cut into chunks, so runs are deterministic for a seed.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Iterator, Sequence
from typing import Protocol

import numpy as np

from firmware_mocks.faults.kinds import KINDS
from firmware_mocks.faults.log import FaultLog
from firmware_mocks.faults.schedule import Fault


class FaultHooks(Protocol):
    """What a mock implements for the device kinds it has (wire kinds need nothing)."""

    def fault_started(self, fault: Fault, t: float) -> None: ...

    def fault_ended(self, fault: Fault, t: float) -> None: ...


class ActiveFault:
    """A fault in progress and its generators: `draw` for whether, `value` for what."""

    def __init__(self, fault: Fault, number: int, seed: int) -> None:
        self.fault = fault
        self.number = number
        draw, value = np.random.SeedSequence([seed, number]).spawn(2)
        self.draw = np.random.default_rng(draw)
        self.value = np.random.default_rng(value)


class FaultTimeline:
    """Transitions of a schedule shifted by `t0` (the device time the schedule counts from)."""

    def __init__(
        self,
        schedule: Sequence[Fault] = (),
        *,
        seed: int = 0,
        t0: float = 0.0,
        log: FaultLog | None = None,
    ) -> None:
        self.seed, self.t0 = seed, t0
        self.log = log if log is not None else FaultLog()
        self.active: list[ActiveFault] = []
        self._heap: list[tuple[float, int, int, int]] = []  # (time, phase 0=start 1=end, seq, n)
        self._faults: dict[int, Fault] = {}
        self._seq = itertools.count()
        self._numbers = itertools.count()
        for fault in schedule:
            self.add(fault)

    def add(self, fault: Fault) -> None:
        """Schedule one more fault (its `at` counts from `t0`)."""
        n = next(self._numbers)
        self._faults[n] = fault
        heapq.heappush(self._heap, (self.t0 + fault.at, 0, next(self._seq), n))

    def next_at(self) -> float:
        """When the next transition is due (inf: none left)."""
        return self._heap[0][0] if self._heap else math.inf

    def due(self, t: float) -> Iterator[tuple[float, ActiveFault, str]]:
        """(time, fault, "start" | "end") of every transition due by `t`, in time order.

        `active` is updated as each is yielded; starts and ends are logged.
        """
        while self._heap and self._heap[0][0] <= t:
            when, phase, _, n = heapq.heappop(self._heap)
            fault = self._faults[n]
            if phase == 0:
                entry = ActiveFault(fault, n, self.seed)
                self.active.append(entry)
                self.log.record(when - self.t0, fault, "start")
                end = self.t0 + fault.end
                if math.isfinite(end):
                    heapq.heappush(self._heap, (end, 1, next(self._seq), n))
                yield when, entry, "start"
            else:
                entry = next((a for a in self.active if a.number == n), None)
                if entry is None:  # ended early by `end_all`
                    del self._faults[n]
                    continue
                self.active.remove(entry)
                self.log.record(when - self.t0, fault, "end")
                del self._faults[n]
                yield when, entry, "end"

    def end_all(self, t: float) -> Iterator[tuple[float, ActiveFault, str]]:
        """End every active fault at `t` (faults scheduled later still start)."""
        for entry in list(self.active):
            self.active.remove(entry)
            self.log.record(t - self.t0, entry.fault, "end")
            yield t, entry, "end"

    def any(self, kind: str) -> ActiveFault | None:
        """The earliest active fault of `kind`, or None."""
        return next((a for a in self.active if a.fault.kind == kind), None)

    def wire(self) -> list[ActiveFault]:
        """Active wire faults that act on every byte (corrupt, drop, insert), schedule order."""
        return [a for a in self.active if KINDS[a.fault.kind].wire and a.fault.kind in _PER_BYTE]


_PER_BYTE = ("corrupt", "drop", "insert")
