"""What the fault wrappers share (`serial.FaultySerial`, `can.FaultyCanNode`): the device's
schedule, `inject` / `clear` from Python, its fault log and counters, and applying each
transition at its own time between the pieces of output the device readied before and after it.

A subclass says how output is read from the device (`_from_device(t)`: items in time order),
when an item was ready (`_ready`), what happens to one (`_pass`) and at a transition
(`_start` / `_end`, which must call `_hook_started` / `_hook_ended` for the device's hooks).
"""

from __future__ import annotations

import collections
from collections.abc import Sequence
from typing import Any, ClassVar

from firmware_mocks.faults.kinds import KINDS
from firmware_mocks.faults.log import FaultLog
from firmware_mocks.faults.schedule import Fault, make_fault
from firmware_mocks.faults.timeline import ActiveFault, FaultTimeline


class FaultWrapper:
    """`device` with the entries of `schedule` for (`device_name`, `robot`), from device time
    `t0`. Entries for other devices are ignored; one of this device's kinds it has no hooks for
    is a TypeError at once."""

    STAT_KEYS: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        device: Any,
        device_name: str,
        schedule: Sequence[Fault] = (),
        *,
        robot: str | None = None,
        seed: int = 0,
        t0: float = 0.0,
        log: FaultLog | None = None,
    ) -> None:
        self.device = device
        self.device_name, self.robot = device_name, robot
        for fault in schedule:
            self._check(fault)
        mine = [f for f in schedule if f.device == device_name and f.robot == robot]
        self.timeline = FaultTimeline(mine, seed=seed, t0=t0, log=log)
        self.counters: collections.Counter[str] = collections.Counter()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.device, name)  # the rest of the mock's face (wheel targets, state)

    # -- faults from Python -------------------------------------------------------------------
    def inject(self, kind: str, t: float, duration: float | None = None, **params: Any) -> Fault:
        """Start a fault of `kind` at device time `t` (checked like a schedule entry)."""
        fault = make_fault(
            kind,
            self.device_name,
            t - self.timeline.t0,
            duration,
            self.robot,
            params,
            robots=None if self.robot is None else (self.robot,),
        )
        self._check(fault)
        self._advance(t)
        self.timeline.add(fault)
        self._advance(t)
        return fault

    def clear(self, t: float) -> None:
        """End every fault in progress at `t` (ones scheduled later still start)."""
        self._advance(t)
        self._collect(t)
        for when, entry, _ in self.timeline.end_all(t):
            self._end(when, entry)

    @property
    def fault_log(self) -> list[dict[str, Any]]:
        return [
            e
            for e in self.timeline.log.events
            if e["device"] == self.device_name and e["robot"] == self.robot
        ]

    def stats(self) -> dict[str, int]:
        """Every counter of `STAT_KEYS` (zeros included) and the device's `fault_counters`."""
        out = dict.fromkeys(self.STAT_KEYS, 0)
        out.update(self.counters)
        out.update(getattr(self.device, "fault_counters", {}))
        return out

    # -- internals ----------------------------------------------------------------------------
    def _check(self, fault: Fault) -> None:
        spec = KINDS[fault.kind]
        if fault.device != self.device_name or spec.wire:
            return
        if not hasattr(self.device, "fault_started"):
            raise TypeError(f"{type(self.device).__name__} has no fault hooks for {fault.kind!r}")

    def _advance(self, t: float) -> None:
        """Apply every transition due by `t`, each at its own time: output readied before it
        passes the faults active until then, output readied at or after it those after."""
        while self.timeline.next_at() <= t:
            when = self.timeline.next_at()
            items = self._from_device(when)
            for item in items:
                if self._ready(item) < when:
                    self._pass(item)
            for at, entry, phase in self.timeline.due(when):
                (self._start if phase == "start" else self._end)(at, entry)
            for item in items:
                if self._ready(item) >= when:
                    self._pass(item)

    def _collect(self, t: float) -> None:
        """The device's output up to `t`, through the faults active now."""
        for item in self._from_device(t):
            self._pass(item)

    def _hook_started(self, t: float, entry: ActiveFault) -> None:
        if not KINDS[entry.fault.kind].wire:
            self.device.fault_started(entry.fault, t)

    def _hook_ended(self, t: float, entry: ActiveFault) -> None:
        if not KINDS[entry.fault.kind].wire:
            self.device.fault_ended(entry.fault, t)

    def _from_device(self, t: float) -> list[Any]:
        raise NotImplementedError

    def _ready(self, item: Any) -> float:
        raise NotImplementedError

    def _pass(self, item: Any) -> None:
        raise NotImplementedError

    def _start(self, t: float, entry: ActiveFault) -> None:
        raise NotImplementedError

    def _end(self, t: float, entry: ActiveFault) -> None:
        raise NotImplementedError
