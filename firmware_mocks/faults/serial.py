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
(+ what waits for the next `transmit`); the device's own `fault_counters` are in `stats()` too.
From Python: `inject(kind, t, duration=None, **params)` and `clear(t)`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from firmware_mocks.device import SerialDevice
from firmware_mocks.faults import wire
from firmware_mocks.faults.log import FaultLog
from firmware_mocks.faults.schedule import Fault
from firmware_mocks.faults.timeline import ActiveFault
from firmware_mocks.faults.wrapper import FaultWrapper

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


class FaultySerial(FaultWrapper):
    """`device` with `schedule` applied from device time `t0` (see the module docstring)."""

    STAT_KEYS = STAT_KEYS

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
        super().__init__(device, device_name, schedule, robot=robot, seed=seed, t0=t0, log=log)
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

    def wheel_speed_targets(self, t: float) -> tuple[float, float]:
        """A motor board's wheel targets after the faults due by `t` (asked every step)."""
        self._advance(t)
        return self.device.wheel_speed_targets(t)

    @property
    def present(self) -> bool:
        """False while unplugged: an endpoint makes its pty vanish and refuses clients."""
        return self.timeline.any("unplug") is None

    @property
    def held(self) -> int:
        """Bytes waiting in the adapter FIFO of a stall in progress."""
        return len(self._held)

    # -- internals ----------------------------------------------------------------------------
    def _from_device(self, t: float) -> list[tuple[float, bytes]]:
        chunks = self.device.transmit(t)
        self.counters["device_bytes"] += sum(len(data) for _, data in chunks)
        return chunks

    def _ready(self, item: tuple[float, bytes]) -> float:
        return item[0]

    def _pass(self, item: tuple[float, bytes]) -> None:
        t_ready, data = item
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
        self._hook_started(t, entry)

    def _end(self, t: float, entry: ActiveFault) -> None:
        kind = entry.fault.kind
        if kind == "stall" and self.timeline.any("stall") is None and self._held:
            self.counters["stall_held_bytes"] += len(self._held)
            self._pending.append((t, bytes(self._held)))
            self._held.clear()
        self._hook_ended(t, entry)
        if kind == "unplug" and self.present and self._dtr_unplugged is not None:
            self.device.set_dtr(self._dtr_unplugged, t)
            self._dtr_unplugged = None
