"""Host driver for the CAN wheel-tick node over any python-can bus (socketcan, slcan, virtual, …).

`feed(msg)` is the sans-I/O core: one received frame in, a `WheelTicks` out when it is a new
WHEEL_TICKS. `poll()` drains what the bus has now without blocking (lockstep); `read()` and
`samples()` block on `bus.recv` for real-time use.

- Lost frames: `gap = (seq − last_seq) % 256`; gap 0 is a duplicate (ignored), gap > 1 counts
  gap − 1 lost frames. Counts are cumulative, so no distance is lost: the next delta spans the gap.
  Past 255 lost frames seq aliases, so when latch times are over 40 s apart the gap comes from them.
- Discontinuities: a delta larger than `margin × max_count_rate × max(Δt, gap · period)`, a seq
  that ran ahead of the time that passed (more than twice the periods in Δt, plus one: a reboot
  restarted the numbering, seen at its first frame whatever the counts), a node reboot (WHEEL_STATUS
  uptime going down) or a rising edge of the sticky counter-reset flag flags the next sample
  `DISCONTINUITY` (odometry re-baselines instead of computing a delta across; `restarts` counts
  the seq restarts, which are not lost frames). A status-reported event already caught since the
  previous status is not flagged twice. `ticks_period` is the node's WHEEL_TICKS period.
- Time: `stamp` is the frame's receive timestamp (whatever clock the bus stamps with: `time.time()`
  for slcan/virtual/socketcan, simulated time for `dcl_hil.transport.can_bus`); `device_time`
  = stamp − latch_age − `t_bus` (one 8-byte frame at 500 kbit/s ≈ 0.25 ms).
- Every frame is accounted once: `frames == samples_out + duplicates + status_frames + ignored +
  error_frames + rejected_total`. Error frames are counted (`error_frames`, `bus_off` for class
  0x040); other IDs, extended and remote frames are someone else's traffic (`ignored`); frames with
  our IDs that cannot be used are `rejected` by reason: `malformed` (payload not 8 bytes) and
  `timestamp` (a WHEEL_TICKS whose receive time is NaN or ±inf: it would make `device_time`
  non-finite and blind every later gap and jump check).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Iterator

import can

from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY, count_delta
from dcl_hil.drivers.encoder.errors import EncoderDisconnected, EncoderTimeout, MalformedFrame
from dcl_hil.errors import ConfigError
from dcl_hil.samples import WheelTicks

CAN_ERR_BUSOFF = 0x040
TICKS_PERIOD = 1.0 / 6.0
SEQ_ALIAS_TIME = 40.0  # [s] beyond this latch-time gap, seq cannot be trusted


class CanWheelEncoder:
    """WHEEL_TICKS/WHEEL_STATUS reader over `bus` (any `can.BusABC`)."""

    def __init__(
        self,
        bus: can.BusABC,
        *,
        max_count_rate: float = 2336.0,
        margin: float = 2.0,
        t_bus: float = 0.25e-3,
        timeout: float = 1.0,
        name: str | None = None,
        ticks_period: float = TICKS_PERIOD,
    ) -> None:
        positive = {
            "max_count_rate": max_count_rate,
            "margin": margin,
            "ticks_period": ticks_period,
        }
        for field, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(field, f"must be a finite number > 0, got {value!r}")
        for field, value in (("t_bus", t_bus), ("timeout", timeout)):
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(field, f"must be a finite number of seconds >= 0, got {value!r}")
        self.bus = bus
        self.name = name or _bus_name(bus)
        self.max_count_rate = max_count_rate
        self.margin = margin
        self.t_bus = t_bus
        self.timeout = timeout
        self.ticks_period = ticks_period
        self.status: can_codec.StatusFrame | None = None
        self._last: WheelTicks | None = None
        self._rebaseline = True
        self._flagged_since_status = False
        self.frames = 0
        self.samples_out = 0
        self.lost = 0
        self.restarts = 0
        self.duplicates = 0
        self.discontinuities = 0
        self.status_frames = 0
        self.rejected: Counter[str] = Counter()
        self.ignored = 0
        self.error_frames = 0
        self.bus_off = 0

    # -- sans-I/O core ------------------------------------------------------------------------
    def feed(self, msg: can.Message) -> WheelTicks | None:
        """Account for one received frame; return the sample if it is a new WHEEL_TICKS."""
        self.frames += 1
        if msg.is_error_frame:
            self.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.bus_off += 1
            return None
        if msg.is_extended_id or msg.is_remote_frame:
            self.ignored += 1
            return None
        try:
            frame = can_codec.decode(msg.arbitration_id, msg.data)
        except MalformedFrame:
            self.rejected["malformed"] += 1
            return None
        if frame is None:
            self.ignored += 1
            return None
        if isinstance(frame, can_codec.StatusFrame):
            self.status_frames += 1
            self._on_status(frame)
            return None
        if not math.isfinite(msg.timestamp):
            self.rejected["timestamp"] += 1
            return None
        return self._on_ticks(frame, msg.timestamp)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def _on_status(self, status: can_codec.StatusFrame) -> None:
        last = self.status
        if (
            last is not None
            and not self._flagged_since_status  # the jump check already caught this one
            and (
                status.uptime_ms < last.uptime_ms
                or status.flags & ~last.flags & can_codec.FLAG_COUNTER_RESET
            )
        ):
            self._rebaseline = True
        self._flagged_since_status = False
        self.status = status

    def _on_ticks(self, frame: can_codec.TicksFrame, stamp: float) -> WheelTicks | None:
        latch = stamp - frame.latch_age - self.t_bus
        flags = self.status.flags & 0x0F if self.status is not None else 0
        last = self._last
        if last is not None and not self._rebaseline:
            dt = latch - last.device_time  # type: ignore[operator]
            gap = self._gap(frame.seq - last.seq, dt)  # type: ignore[operator]
            if gap == 0:
                self.duplicates += 1
                return None
            if gap is None:  # stamps so far apart that their distance overflows
                self._rebaseline = True
            elif dt <= SEQ_ALIAS_TIME and gap > 2 * max(round(dt / self.ticks_period), 1) + 1:
                self.restarts += 1  # seq ran ahead of time: the node restarted its numbering
                self._rebaseline = True
            else:
                self.lost += gap - 1
                allowed = self.margin * self.max_count_rate * max(dt, gap * self.ticks_period)
                dl = count_delta(frame.left, last.left, 24)
                dr = count_delta(frame.right, last.right, 24)
                if max(abs(dl), abs(dr)) > allowed:
                    self._rebaseline = True
        if self._rebaseline:
            flags |= DISCONTINUITY
            if last is not None:
                self.discontinuities += 1
                self._flagged_since_status = True
            self._rebaseline = False
        ticks = WheelTicks(
            stamp=stamp,
            left=frame.left,
            right=frame.right,
            counter_bits=24,
            seq=frame.seq,
            device_time=latch,
            latch_age=frame.latch_age,
            flags=flags,
        )
        self._last = ticks
        self.samples_out += 1
        return ticks

    def _gap(self, dseq: int, dt: float) -> int | None:
        """Frames from the last sample to this one (0: a duplicate); None if `dt` overflowed."""
        periods = dt / self.ticks_period
        if not math.isfinite(periods):
            return None
        gap = dseq % 256
        return max(gap, round(periods)) if dt > SEQ_ALIAS_TIME else gap

    # -- I/O ----------------------------------------------------------------------------------
    def _recv(self, timeout: float | None) -> can.Message | None:
        try:
            return self.bus.recv(timeout)
        except can.CanError as exc:
            raise EncoderDisconnected(
                f"CAN {self.name}: {exc}; check the interface is up, the bitrate "
                f"(500 kbit/s assumed), termination and the adapter cable"
            ) from exc

    def poll(self) -> list[WheelTicks]:
        """Every sample in the frames the bus holds now (never blocks)."""
        out: list[WheelTicks] = []
        while (msg := self._recv(0.0)) is not None:
            ticks = self.feed(msg)
            if ticks is not None:
                out.append(ticks)
        return out

    def read(self, timeout: float | None = None) -> WheelTicks:
        """The next sample, waiting up to `timeout` (default: the driver's) wall-clock seconds."""
        limit = self.timeout if timeout is None else timeout
        before = self._tally()
        deadline = time.monotonic() + limit
        while (remaining := deadline - time.monotonic()) > 0:
            msg = self._recv(remaining)
            if msg is not None and (ticks := self.feed(msg)) is not None:
                return ticks
        arrived = self._tally() - before
        seen = ", ".join(f"{n} {what}" for what, n in arrived.items()) or "no frame at all"
        raise EncoderTimeout(
            f"CAN {self.name}: expected a new WHEEL_TICKS frame (ID 0x120, 8 bytes, 6 per second) "
            f"within {limit} s; received {seen}. Check that the wheel-tick node is powered and "
            f"on this bus, that the bitrate matches the node's (500 kbit/s), and the bus state "
            f"(ip -details link show)"
        )

    def _tally(self) -> Counter[str]:
        """Frames seen so far by what they were, for the timeout message."""
        return Counter(
            {
                "duplicate WHEEL_TICKS": self.duplicates,
                "WHEEL_STATUS": self.status_frames,
                "frames with other IDs": self.ignored,
                "error frames": self.error_frames - self.bus_off,
                "bus-off error frames": self.bus_off,
                "malformed WHEEL_TICKS/STATUS": self.rejected["malformed"],
                "WHEEL_TICKS with a NaN/inf timestamp": self.rejected["timestamp"],
            }
        )

    def samples(self, count: int | None = None) -> Iterator[WheelTicks]:
        n = 0
        while count is None or n < count:
            yield self.read()
            n += 1


def _bus_name(bus: can.BusABC) -> str:
    """How messages name `bus`: its channel_info when the interface sets one, else its class."""
    info = getattr(bus, "channel_info", "unknown")
    return repr(info) if info != "unknown" else f"{type(bus).__name__} bus"
