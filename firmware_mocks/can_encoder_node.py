"""The wheel-tick microcontroller on CAN: latches both counts together and publishes them.

WHEEL_TICKS every `ticks_period` (1/6 s) and WHEEL_STATUS every `status_period` (1 s), scheduled
on the node's own clock from `boot_time`, encoded with the shipped DBC (`can_codec`). Counts are
`floor(angle · CPR / 2π)` of the `WheelSource` angles (never accumulated increments), kept wide and
sent as their low 24 bits. `latch_age` is the real delay from latch to queuing (`queue_delay`,
plus optional uniform latch jitter).

Lockstep: `transmit(t)` returns the frames queued up to `t` (timestamps = queue times), in order,
without threads; `send_due(bus, t)` sends them on any python-can bus. `set_encoder_fault(left,
right)` sets flags bits 0/1.

Faults (`firmware_mocks.faults`, through `fault_started` / `fault_ended`; `faults.can.FaultyCanNode`
schedules them and adds the bus-side kinds `drop`, `stall`, `late`):

- `bus_off`: the controller left the bus: frames latched while it lasts are lost (their seq numbers
  used up, counted in `fault_counters["bus_off_frames"]`) and TX overflow (flag bit 3) is raised;
- `reboot` (instant): the firmware restarts: uptime, both seq numbers and the counters from 0;
- `counter_reset` (instant): the counters restart from 0 and the sticky flag bit 2 is set;
- `stuck`: the counts freeze while the wheels turn (a lost encoder signal, silent: no flag); at the
  end counting resumes from the frozen value, so the distance turned meanwhile is never seen.

Host clock jumps: the node publishes on its own clock whether or not anyone listens, so frames it
queued while the host's clock jumped (lockstep stalled, a caller passing a far later `t`) were on
the bus and are gone, not a backlog. `transmit(t)` sends only the frames of the last
`max_catch_up` seconds (1 s: every frame of any normal service period); older ones are not built
(bounded work), their seq numbers are used up, as the host would see after its adapter's FIFO
overflowed, and they are counted in `skipped` (apart from `dropped`, the fault losses).

Left/right: the node's `left_count` is the left wheel, positive forward, unless `invert` says a
wheel's encoder counts backward.
"""

from __future__ import annotations

import collections
import math
import random
from typing import TYPE_CHECKING

import can

from dcl_hil.drivers.encoder import can_codec as codec
from firmware_mocks.device import WheelSource

if TYPE_CHECKING:
    from firmware_mocks.faults.schedule import Fault


class CanEncoderNode:
    """Emulated wheel-tick node (see module docstring)."""

    def __init__(
        self,
        wheels: WheelSource,
        *,
        counts_per_rev: int = 980,
        ticks_period: float = 1.0 / 6.0,
        status_period: float = 1.0,
        boot_time: float = 0.0,
        queue_delay: float = 0.5e-3,
        latch_jitter: float = 0.0,
        supply_voltage: float = 24.0,
        invert: tuple[bool, bool] = (False, False),
        seed: int = 0,
        max_catch_up: float = 1.0,
    ) -> None:
        self.wheels = wheels
        self.counts_per_rev = counts_per_rev
        self.ticks_period = ticks_period
        self.status_period = status_period
        self.queue_delay = queue_delay
        self.latch_jitter = latch_jitter
        self.supply_voltage = supply_voltage
        self.invert = invert
        self.max_catch_up = max_catch_up
        self._rng = random.Random(seed)
        self._bus_off = 0  # bus_off faults in progress
        self._stuck = 0  # stuck faults in progress
        self._frozen = (0, 0)  # raw counts when the counters stuck
        self.fault_flags = 0
        self.fault_counters: collections.Counter[str] = collections.Counter()
        self.skipped = 0
        self._boot(boot_time)

    def _boot(self, t: float) -> None:
        """Start (or restart) the firmware at `t`: uptime, sequence numbers and counters from 0."""
        self.boot_time = t
        self._k_ticks = 1
        self._k_status = 1
        self.ticks_seq = 0
        self.status_seq = 0
        self.fault_flags &= codec.FLAG_LEFT_FAULT | codec.FLAG_RIGHT_FAULT
        self._offset = self._counting(t)

    # -- faults ---------------------------------------------------------------------------------
    def fault_started(self, fault: Fault, t: float) -> None:
        kind = fault.kind
        if kind == "bus_off":
            self._bus_off += 1
        elif kind == "reboot":
            self._boot(t)
        elif kind == "counter_reset":
            self._offset = self._counting(t)
            self.fault_flags |= codec.FLAG_COUNTER_RESET
        elif kind == "stuck":
            if not self._stuck:
                self._frozen = self._raw_counts(t)
            self._stuck += 1

    def fault_ended(self, fault: Fault, t: float) -> None:
        if fault.kind == "bus_off":
            self._bus_off -= 1
        elif fault.kind == "stuck":
            self._stuck -= 1
            if not self._stuck:  # resume from the frozen counts
                now = self._raw_counts(t)
                self._offset = tuple(
                    o + n - f for o, n, f in zip(self._offset, now, self._frozen, strict=True)
                )

    def set_encoder_fault(self, left: bool, right: bool) -> None:
        self.fault_flags &= ~(codec.FLAG_LEFT_FAULT | codec.FLAG_RIGHT_FAULT)
        self.fault_flags |= (codec.FLAG_LEFT_FAULT if left else 0) | (
            codec.FLAG_RIGHT_FAULT if right else 0
        )

    # -- lockstep -------------------------------------------------------------------------------
    def counts(self, t: float) -> tuple[int, int]:
        """(left, right) wide counters at `t`."""
        raw = self._counting(t)
        return raw[0] - self._offset[0], raw[1] - self._offset[1]

    def transmit(self, t: float) -> list[can.Message]:
        """Frames queued in (last call, t], in time order (at most `max_catch_up` s of them)."""
        horizon = t - self.max_catch_up
        behind = self._frames_before(horizon, self._k_ticks, self.ticks_period)
        self._k_ticks += behind
        self.ticks_seq = (self.ticks_seq + behind) % 256
        missed = self._frames_before(horizon, self._k_status, self.status_period)
        self._k_status += missed
        self.status_seq = (self.status_seq + missed) % 256
        self.skipped += behind + missed
        due: list[tuple[float, can.Message]] = []
        while (latch := self.boot_time + self._k_ticks * self.ticks_period) <= t:
            self._k_ticks += 1
            if self.latch_jitter:
                latch += self._rng.uniform(0.0, self.latch_jitter)
            age = self.queue_delay
            left, right = self.counts(latch)
            seq, self.ticks_seq = self.ticks_seq, (self.ticks_seq + 1) % 256
            if self._bus_off:
                self._lost()
                continue
            due.append(
                (latch + age, codec.encode_ticks(left, right, seq, age, timestamp=latch + age))
            )
        while (ts := self.boot_time + self._k_status * self.status_period) <= t:
            self._k_status += 1
            seq, self.status_seq = self.status_seq, (self.status_seq + 1) % 256
            if self._bus_off:
                self._lost()
                continue
            uptime = round((ts - self.boot_time) * 1e3)
            msg = codec.encode_status(uptime, self.fault_flags, self.supply_voltage, seq, ts)
            due.append((ts, msg))
        due.sort(key=lambda item: item[0])
        return [msg for _, msg in due]

    def send_due(self, bus: can.BusABC, t: float) -> int:
        """Send every frame due by `t` on `bus`; return how many."""
        frames = self.transmit(t)
        for msg in frames:
            bus.send(msg)
        return len(frames)

    def _frames_before(self, horizon: float, k: int, period: float) -> int:
        """How many frames of the schedule from number `k` are due at or before `horizon`."""
        if self.boot_time + k * period > horizon:
            return 0
        k_next = max(k + 1, math.floor((horizon - self.boot_time) / period))
        while k_next > k + 1 and self.boot_time + (k_next - 1) * period > horizon:
            k_next -= 1  # (the quotient rounded up)
        while self.boot_time + k_next * period <= horizon:
            k_next += 1
        return k_next - k

    def _lost(self) -> None:
        """A frame queued while bus-off: lost, and the TX overflow flag raised."""
        self.fault_flags |= codec.FLAG_TX_OVERFLOW
        self.fault_counters["bus_off_frames"] += 1

    def _counting(self, t: float) -> tuple[int, int]:
        """The raw counts the counters hold at `t`: frozen while `stuck`."""
        return self._frozen if self._stuck else self._raw_counts(t)

    def _raw_counts(self, t: float) -> tuple[int, int]:
        scale = self.counts_per_rev / (2.0 * math.pi)
        angles = self.wheels.wheel_angles(t)
        left, right = (-a if inv else a for a, inv in zip(angles, self.invert, strict=True))
        return math.floor(left * scale), math.floor(right * scale)
