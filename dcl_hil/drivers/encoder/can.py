"""Host driver for the CAN wheel-tick node over any python-can bus (socketcan, slcan, virtual, …).

`feed(msg)` is the sans-I/O core: one received frame in, a `WheelTicks` out when it is a new
WHEEL_TICKS. `poll()` drains what the bus has now without blocking (lockstep); `read()` and
`samples()` block on `bus.recv` for real-time use.

- Lost frames: `gap = (seq − last_seq) % 256`; gap 0 is a duplicate (ignored), gap > 1 counts
  gap − 1 lost frames. Counts are cumulative, so no distance is lost: the next delta spans the gap.
  Past 255 lost frames seq aliases, so when latch times are over 40 s apart the gap comes from them.
- Discontinuities: a delta larger than `margin × max_count_rate × max(Δt, gap · period)`, a node
  reboot (WHEEL_STATUS uptime going down) or a rising edge of the sticky counter-reset flag flags
  the next sample `DISCONTINUITY` (odometry re-baselines instead of computing a delta across). A
  status-reported event already caught by the jump check since the previous status is not flagged
  twice. A reboot restarts seq, so the frames it seems to skip are counted in `lost` once [INF].
- Time: `stamp` is the frame's receive timestamp (whatever clock the bus stamps with: `time.time()`
  for slcan/virtual/socketcan, simulated time for `dcl_hil.transport.can_bus`); `device_time`
  = stamp − latch_age − `t_bus` (one 8-byte frame at 500 kbit/s ≈ 0.25 ms).
- Error frames are counted (`error_frames`, `bus_off` for class 0x040); malformed frames with our
  IDs are counted in `rejected`; other IDs are someone else's traffic (`ignored`).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import can

from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY, count_delta
from dcl_hil.drivers.encoder.errors import EncoderDisconnected, EncoderTimeout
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
    ) -> None:
        self.bus = bus
        self.max_count_rate = max_count_rate
        self.margin = margin
        self.t_bus = t_bus
        self.timeout = timeout
        self.status: can_codec.StatusFrame | None = None
        self._last: WheelTicks | None = None
        self._rebaseline = True
        self._flagged_since_status = False
        self.frames = 0
        self.samples_out = 0
        self.lost = 0
        self.duplicates = 0
        self.discontinuities = 0
        self.rejected = 0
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
        except (ValueError, KeyError):  # wrong length or undecodable payload
            self.rejected += 1
            return None
        if frame is None:
            self.ignored += 1
            return None
        if isinstance(frame, can_codec.StatusFrame):
            self._on_status(frame)
            return None
        return self._on_ticks(frame, msg.timestamp)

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
            gap = (frame.seq - last.seq) % 256  # type: ignore[operator]
            dt = latch - last.device_time  # type: ignore[operator]
            if dt > SEQ_ALIAS_TIME:
                gap = max(gap, round(dt / TICKS_PERIOD))
            if gap == 0:
                self.duplicates += 1
                return None
            self.lost += gap - 1
            allowed = self.margin * self.max_count_rate * max(dt, gap * TICKS_PERIOD)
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

    # -- I/O ----------------------------------------------------------------------------------
    def _recv(self, timeout: float | None) -> can.Message | None:
        try:
            return self.bus.recv(timeout)
        except can.CanError as exc:
            raise EncoderDisconnected(
                f"CAN bus {self.bus.channel_info}: {exc}; check the interface is up, the bitrate "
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
        deadline = time.monotonic() + limit
        while (remaining := deadline - time.monotonic()) > 0:
            msg = self._recv(remaining)
            if msg is not None and (ticks := self.feed(msg)) is not None:
                return ticks
        raise EncoderTimeout(
            f"CAN bus {self.bus.channel_info}: no WHEEL_TICKS (0x120) within {limit} s "
            f"({self.error_frames} error frames, {self.bus_off} bus-off); check the node's power, "
            f"the bitrate and the bus state (ip -details link show)"
        )

    def samples(self, count: int | None = None) -> Iterator[WheelTicks]:
        n = 0
        while count is None or n < count:
            yield self.read()
            n += 1
