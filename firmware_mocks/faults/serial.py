"""`FaultySerial`: a serial mock seen through its fault schedule, itself a `SerialDevice`.

It sits between the mock and whatever carries its bytes (a lockstep `SerialLink`, a pty or an
RFC 2217 endpoint), so every transport gets the same faults:

- wire kinds act on the device's output bytes by their ready time: `corrupt`, `drop`, `insert`
  byte by byte; `stall` holds the output (the first `fifo` bytes go when it ends, the rest are
  lost); `burst` puts `length` random bytes on the line;
- `unplug` cuts both directions (what the device sends is lost, the host's bytes reach nothing)
  and tells the device, which powers off and comes back in its power-on state; an endpoint asks
  `present` to make its pty vanish and drop its RFC 2217 client;
- every other kind goes to the device's `fault_started` / `fault_ended` hooks at its exact time.

Nothing is lost uncounted: `stats()` says how many bytes each fault changed, so that
device_bytes − dropped − stall_lost − unplugged_device + inserted + burst = handed_on + `held`
(+ what waits for the next `transmit`).
From Python: `inject(kind, t, duration=None, **params)` and `clear(t)`.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from firmware_mocks.device import SerialDevice
from firmware_mocks.faults import wire
from firmware_mocks.faults.kinds import KINDS
from firmware_mocks.faults.log import FaultLog
from firmware_mocks.faults.schedule import Fault, make_fault
from firmware_mocks.faults.timeline import ActiveFault, FaultTimeline

STAT_KEYS = (
    "device_bytes",  # bytes the device put on its UART
    "corrupted_bytes",
    "dropped_bytes",
    "inserted_bytes",
    "burst_bytes",
    "stall_held_bytes",  # held in the adapter FIFO during a stall, sent when it ended
    "stall_lost_bytes",  # beyond the FIFO: lost
    "unplugged_device_bytes",  # sent by the device while unplugged: lost
    "unplugged_host_bytes",  # sent by the host while unplugged: reached nothing
    "handed_on_bytes",  # what the transport got
)


class FaultySerial:
    """`device` with `schedule` applied from device time `t0` (see the module docstring)."""

    def __init__(
        self,
        device: SerialDevice,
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
        self._pending: list[tuple[float, bytes]] = []
        self._held = bytearray()
        self._fifo = 0
        self._dtr_unplugged: bool | None = None

    # -- SerialDevice -----------------------------------------------------------------------
    @property
    def baudrate(self) -> int:
        return self.device.baudrate

    def receive(self, data: bytes, t: float) -> None:
        self._advance(t)
        if not self.present:
            self.counters["unplugged_host_bytes"] += len(data)
            return
        self.device.receive(data, t)

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        self._advance(t)
        self._collect(t)
        out, self._pending = self._pending, []
        self.counters["handed_on_bytes"] += sum(len(d) for _, d in out)
        return out

    def set_dtr(self, level: bool, t: float) -> None:
        self._advance(t)
        if self.present:
            self.device.set_dtr(level, t)
        else:
            self._dtr_unplugged = bool(level)  # the line's level when it is plugged in again

    def next_ready(self) -> float:
        """When output may next be due (for transports that skip idle services): the device's
        next answer (-inf if it does not tell), the next fault transition, or now if bytes wait."""
        if self._pending:
            return -math.inf
        ready = getattr(self.device, "next_ready", None)
        return min(-math.inf if ready is None else ready(), self.timeline.next_at())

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
    def present(self) -> bool:
        """False while unplugged: an endpoint makes its pty vanish and refuses clients."""
        return self.timeline.any("unplug") is None

    @property
    def fault_log(self) -> list[dict[str, Any]]:
        return [
            e
            for e in self.timeline.log.events
            if e["device"] == self.device_name and e["robot"] == self.robot
        ]

    @property
    def held(self) -> int:
        """Bytes waiting in the adapter FIFO of a stall in progress."""
        return len(self._held)

    def stats(self) -> dict[str, int]:
        out = dict.fromkeys(STAT_KEYS, 0)
        out.update(self.counters)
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
            chunks = self._from_device(when)
            for chunk in chunks:
                if chunk[0] < when:
                    self._pass(*chunk)
            for at, entry, phase in self.timeline.due(when):
                (self._start if phase == "start" else self._end)(at, entry)
            for chunk in chunks:
                if chunk[0] >= when:
                    self._pass(*chunk)

    def _collect(self, t: float) -> None:
        """The device's output up to `t`, through the faults active now."""
        for chunk in self._from_device(t):
            self._pass(*chunk)

    def _from_device(self, t: float) -> list[tuple[float, bytes]]:
        chunks = self.device.transmit(t)
        self.counters["device_bytes"] += sum(len(data) for _, data in chunks)
        return chunks

    def _pass(self, t_ready: float, data: bytes) -> None:
        if not self.present:
            self.counters["unplugged_device_bytes"] += len(data)
            return
        per_byte = self.timeline.wire()
        if per_byte:
            arr = np.frombuffer(data, np.uint8)
            for entry in per_byte:
                arr, n = wire.PER_BYTE[entry.fault.kind](arr, entry)
                self.counters[wire.COUNTER[entry.fault.kind]] += n
            data = arr.tobytes()
        if not data:
            return
        if self.timeline.any("stall") is not None:
            room = max(self._fifo - len(self._held), 0)
            self._held += data[:room]
            self.counters["stall_lost_bytes"] += max(len(data) - room, 0)
            return
        self._pending.append((t_ready, data))

    def _start(self, t: float, entry: ActiveFault) -> None:
        kind = entry.fault.kind
        if kind == "stall" and self.timeline.any("stall") is entry:
            self._fifo = int(entry.fault.params["fifo"])
        elif kind == "burst" and self.present:  # line noise: not held by a stalled adapter
            data = wire.garbage(entry)
            self.counters["burst_bytes"] += len(data)
            self._pending.append((t, data))
        elif kind == "unplug":
            self.counters["stall_lost_bytes"] += len(self._held)
            self._held.clear()
        if not KINDS[kind].wire:
            self.device.fault_started(entry.fault, t)

    def _end(self, t: float, entry: ActiveFault) -> None:
        kind = entry.fault.kind
        if kind == "stall" and self.timeline.any("stall") is None and self._held:
            self.counters["stall_held_bytes"] += len(self._held)
            self._pending.append((t, bytes(self._held)))
            self._held.clear()
        if not KINDS[kind].wire:
            self.device.fault_ended(entry.fault, t)
        if kind == "unplug" and self.present and self._dtr_unplugged is not None:
            self.device.set_dtr(self._dtr_unplugged, t)
            self._dtr_unplugged = None
