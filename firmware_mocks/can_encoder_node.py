"""The wheel-tick microcontroller on CAN: latches both counts together and publishes them.

WHEEL_TICKS every `ticks_period` (1/6 s) and WHEEL_STATUS every `status_period` (1 s), scheduled
on the node's own clock from `boot_time`, encoded with the shipped DBC (`can_codec`). Counts are
`floor(angle · CPR / 2π)` of the `WheelSource` angles (never accumulated increments), kept wide and
sent as their low 24 bits. `latch_age` is the real delay from latch to queuing (`queue_delay`,
plus optional uniform latch jitter).

Lockstep: `transmit(t)` returns the frames queued up to `t` (timestamps = queue times), in order,
without threads; `send_due(bus, t)` sends them on any python-can bus. Faults: `drop_next(n)` and
`drop_probability` (frames lost, seq still advances), `reset_counters(t)` (zero + sticky flag
bit 2), `set_encoder_fault(left, right)` (flags bits 0/1), `reboot(t)` (uptime, seq and counters
restart), `bus_off(t, duration)` (silent; frames meant for that time are lost and TX overflow,
bit 3, is raised).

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

import math
import random

import can

from dcl_hil.drivers.encoder import can_codec as codec
from firmware_mocks.device import WheelSource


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
        self.drop_probability = 0.0
        self._rng = random.Random(seed)
        self._drop = 0
        self._bus_off_until = -math.inf
        self.fault_flags = 0
        self.dropped = 0
        self.skipped = 0
        self.reboot(boot_time)

    def reboot(self, t: float) -> None:
        """Start (or restart) the firmware at `t`: uptime, sequence numbers and counters from 0."""
        self.boot_time = t
        self._k_ticks = 1
        self._k_status = 1
        self.ticks_seq = 0
        self.status_seq = 0
        self.fault_flags &= codec.FLAG_LEFT_FAULT | codec.FLAG_RIGHT_FAULT
        self._offset = self._raw_counts(t)

    # -- faults ---------------------------------------------------------------------------------
    def drop_next(self, n: int) -> None:
        """Lose the next `n` WHEEL_TICKS frames (their seq numbers are used up)."""
        self._drop += n

    def reset_counters(self, t: float) -> None:
        self._offset = self._raw_counts(t)
        self.fault_flags |= codec.FLAG_COUNTER_RESET

    def set_encoder_fault(self, left: bool, right: bool) -> None:
        self.fault_flags &= ~(codec.FLAG_LEFT_FAULT | codec.FLAG_RIGHT_FAULT)
        self.fault_flags |= (codec.FLAG_LEFT_FAULT if left else 0) | (
            codec.FLAG_RIGHT_FAULT if right else 0
        )

    def bus_off(self, t: float, duration: float) -> None:
        self._bus_off_until = t + duration

    # -- lockstep -------------------------------------------------------------------------------
    def counts(self, t: float) -> tuple[int, int]:
        """(left, right) wide counters at `t`."""
        raw = self._raw_counts(t)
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
            if self._lost(latch + age):
                continue
            due.append(
                (latch + age, codec.encode_ticks(left, right, seq, age, timestamp=latch + age))
            )
        while (ts := self.boot_time + self._k_status * self.status_period) <= t:
            self._k_status += 1
            seq, self.status_seq = self.status_seq, (self.status_seq + 1) % 256
            if ts < self._bus_off_until:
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

    def _lost(self, t_queue: float) -> bool:
        if t_queue < self._bus_off_until:
            self.fault_flags |= codec.FLAG_TX_OVERFLOW
        elif self._drop > 0:
            self._drop -= 1
        elif self.drop_probability and self._rng.random() < self.drop_probability:
            pass
        else:
            return False
        self.dropped += 1
        return True

    def _raw_counts(self, t: float) -> tuple[int, int]:
        scale = self.counts_per_rev / (2.0 * math.pi)
        angles = self.wheels.wheel_angles(t)
        left, right = (-a if inv else a for a, inv in zip(angles, self.invert, strict=True))
        return math.floor(left * scale), math.floor(right * scale)
