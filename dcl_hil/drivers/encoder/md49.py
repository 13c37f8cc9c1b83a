"""Host driver for the Devantech MD49 board: encoder polling, speed commands, configuration.

The port is a pyserial URL (`/dev/ttyUSB0`, `rfc2217://127.0.0.1:P`, a pty path, `loop://`) opened
with `serial.serial_for_url`, or an already open port object with the pyserial subset
(`read/write/in_waiting/close`), e.g. `dcl_hil.transport.WirePort`.

One poll: flush stale input (counted as rejected: a late reply would otherwise shift every later
reading undetectably) → write `00 25` → read exactly 8 bytes → decode `>ii`. A short read is a
miss, never a partial decode; misses are retried, then the port is reopened, then `EncoderTimeout`.
After a miss the next blocking request first waits one `timeout` for the rest of the missed reply
and drops it (the flush alone cannot catch bytes still in flight on a slow link).

Power cycles (reference §3.2: re-baseline after a reconnect that may have been one). The counters
are cumulative, so a lost reply loses no distance; but a board that lost power counts from 0 again.
After a reopen or a silence as long as the retries (lockstep: more than `retries` polls in a row
unanswered) the next sample is a suspect: it keeps the baseline only when both readings are too
far from 0 to be counts since a power-on (|count| > the bound below) and its delta is within the
bound; otherwise it re-baselines (`DISCONTINUITY`: the distance over the outage is lost, never
turned into a jump). Any delta beyond `margin × max_count_rate × max(Δt, period)` (more than the
wheels can turn) re-baselines too: a brown-out between two polls the port did not show.
`discontinuities` counts the re-baselines after the first sample.

Times come from `clock` (default `time.monotonic`). A sample's `stamp` is the arrival of its last
byte (`port.last_arrival_time()` when the port offers it, else `clock()` after the read);
`device_time` is the estimated latch: request write time + request wire time (the board latches when
the command byte completes). Two ways to use it:

- blocking: `read_encoders()`, `samples(n)` (paced at `rate_hz` with `sleep`);
- lockstep, non-blocking: `start_read_encoders()` then `collect()` each step, which returns the
  sample once its bytes are in, None before; it never advances any clock.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import serial

from dcl_hil.drivers.encoder import md49_protocol as p
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY, count_delta
from dcl_hil.drivers.encoder.errors import EncoderDisconnected, EncoderTimeout, EncoderUsageError
from dcl_hil.errors import ConfigError
from dcl_hil.samples import WheelTicks
from dcl_hil.transport.uart import byte_time

MAX_LATE_BYTES = 64  # a drain after a miss reads at most this (a late reply is at most 8)
CHECK = "check the 24 V supply, the TX/RX wiring and the baud jumper (38400 fitted, 9600 removed)"


class MD49:
    """One MD49 board. Motor 1 is reported as `WheelTicks.left`, motor 2 as `.right`."""

    def __init__(
        self,
        port: str | Any,
        *,
        baudrate: int = 38400,
        timeout: float = 0.05,
        rate_hz: float = 6.0,
        retries: int = 2,
        reopen_attempts: int = 3,
        backoff: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        max_count_rate: float = 2336.0,
        margin: float = 2.0,
    ) -> None:
        positive = {"rate_hz": rate_hz, "max_count_rate": max_count_rate, "margin": margin}
        for field, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(field, f"must be a finite number > 0, got {value!r}")
        self.url = port if isinstance(port, str) else getattr(port, "name", repr(port))
        self.baudrate = baudrate
        self.timeout = timeout
        self.period = 1.0 / rate_hz
        self.max_count_rate = max_count_rate
        self.margin = margin
        self.retries = retries
        self.reopen_attempts = reopen_attempts
        self.backoff = backoff
        self.clock = clock
        self.sleep = sleep
        self.reader = p.ReplyReader()
        self.reconnects = 0
        self.mode = 0  # the speed encoding `set_speeds` uses; `set_mode`/`speeds` update it
        self._deadline = float("inf")
        self._rebaseline = True
        self._suspect = False  # the board may have been power-cycled since the last sample
        self._last: WheelTicks | None = None
        self.discontinuities = 0
        self._silent = 0  # lockstep polls unanswered in a row
        self._late = False  # a reply missed: its bytes may still come
        self._owns_port = isinstance(port, str)
        if self._owns_port:
            try:
                self._port = self._open()
            except (OSError, ValueError) as exc:
                raise EncoderDisconnected(
                    f"MD49: cannot open {self.url!r}: {exc}; check the port name, that the USB "
                    f"adapter is plugged in and that you may open it (dialout group)"
                ) from exc
        else:
            self._port = port

    # -- lifecycle ------------------------------------------------------------------------------
    def _open(self) -> Any:
        return serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=self.timeout)

    def reopen(self) -> None:
        """Close and reopen the port with growing back-off; the next sample is a suspect."""
        last: Exception | None = None
        for attempt in range(self.reopen_attempts):
            with contextlib.suppress(OSError):
                self._port.close()
            self.sleep(self.backoff * (attempt + 1))
            try:
                if self._owns_port:
                    self._port = self._open()
                else:
                    self._port.open()
                self.reconnects += 1
                self._suspect = True
                self.reader.abandon()
                return
            except OSError as exc:  # SerialException included
                last = exc
        raise EncoderDisconnected(
            f"MD49 on {self.url}: could not reopen after {self.reopen_attempts} attempts "
            f"({last}); check the cable/USB adapter and that no other program holds the port"
        )

    def close(self) -> None:
        self._port.close()

    def __enter__(self) -> MD49:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- blocking requests ----------------------------------------------------------------------
    def read_encoders(self) -> WheelTicks:
        """Both counters latched together (GET ENCODERS), with retries and reopen on failure."""
        reply = self._transact(p.Command.GET_ENCODERS)
        return self._ticks(reply)

    def samples(self, count: int | None = None) -> Iterator[WheelTicks]:
        """Poll at `rate_hz` (sleeping between polls), `count` samples or forever."""
        n = 0
        next_t = self.clock()
        while count is None or n < count:
            yield self.read_encoders()
            n += 1
            next_t += self.period
            delay = next_t - self.clock()
            if delay > 0:
                self.sleep(delay)
            else:
                next_t = self.clock()  # fell behind: do not burst to catch up

    def get(self, command: p.Command) -> int | tuple[int, ...]:
        """Any GET command's decoded value (see `md49_protocol.decode_reply`)."""
        return self._transact(p.Command(command)).value

    def volts(self) -> int:
        return int(self.get(p.Command.GET_VOLTS))  # type: ignore[arg-type]

    def currents(self) -> tuple[float, float]:
        """(motor 1, motor 2) current [A]; both scaled alike (the byte is 10 × A)."""
        _, c1, c2 = self.get(p.Command.GET_VI)  # type: ignore[misc]
        return c1 / 10.0, c2 / 10.0

    def error(self) -> int:
        """The error byte (`md49_protocol.ERR_*` bits)."""
        return int(self.get(p.Command.GET_ERROR))  # type: ignore[arg-type]

    def version(self) -> int:
        return int(self.get(p.Command.GET_VERSION))  # type: ignore[arg-type]

    def speeds(self) -> tuple[int, int]:
        """(speed 1, speed 2/turn) setpoints in the board's current mode (read with GET MODE)."""
        self.mode = int(self.get(p.Command.GET_MODE))  # type: ignore[arg-type]
        s1 = self.get(p.Command.GET_SPEED_1)
        s2 = self.get(p.Command.GET_SPEED_2)
        return p.speed_value(int(s1), self.mode), p.speed_value(int(s2), self.mode)  # type: ignore[arg-type]

    # -- SET commands (no reply) ----------------------------------------------------------------
    def set_speeds(self, speed1: int, speed2: int) -> None:
        """Motor 1 and motor 2 (or speed and turn in modes 2/3) in the current mode's encoding.

        Re-send every cycle: the board stops the motors after 2 s without commands.
        """
        b1, b2 = p.speed_byte(speed1, self.mode), p.speed_byte(speed2, self.mode)
        self._write(p.encode(p.Command.SET_SPEED_1, b1) + p.encode(p.Command.SET_SPEED_2_TURN, b2))

    def set_mode(self, mode: int) -> None:
        if mode not in (0, 1, 2, 3):
            raise EncoderUsageError(f"MD49 mode must be 0..3, got {mode!r}")
        self._write(p.encode(p.Command.SET_MODE, mode))
        self.mode = mode

    def set_acceleration(self, accel: int) -> None:
        if accel not in range(1, 11):
            raise EncoderUsageError(f"MD49 acceleration must be 1..10, got {accel!r}")
        self._write(p.encode(p.Command.SET_ACCELERATION, accel))

    def reset_encoders(self) -> None:
        """Zero both counters; the next sample re-baselines instead of producing a delta."""
        self._write(p.encode(p.Command.RESET_ENCODERS))
        self._rebaseline = True

    def set_regulator(self, enabled: bool) -> None:
        cmd = p.Command.ENABLE_REGULATOR if enabled else p.Command.DISABLE_REGULATOR
        self._write(p.encode(cmd))

    def set_timeout(self, enabled: bool) -> None:
        self._write(p.encode(p.Command.ENABLE_TIMEOUT if enabled else p.Command.DISABLE_TIMEOUT))

    # -- lockstep, non-blocking -----------------------------------------------------------------
    def start_read_encoders(self) -> None:
        """Flush and write GET ENCODERS; `collect()` returns the sample when it has arrived."""
        if self.reader.pending is not None:
            self._missed()
        try:
            self._flush()
        except OSError:
            self.reopen()
        t = self.clock()
        self._write(self.reader.request(p.Command.GET_ENCODERS, t))
        self._deadline = t + self.timeout

    def collect(self) -> WheelTicks | None:
        """The pending poll's sample if all 8 bytes are in; None if not yet or if it timed out
        (then the miss is counted in `reader.misses` and no poll is pending). Only a failing port
        (reopened with `sleep` back-off) makes it wait."""
        if self.reader.pending is None:
            return None
        try:
            waiting = self._port.in_waiting
            if waiting:
                self.reader.receive_data(self._port.read(waiting), self._arrival())
        except OSError:
            self.reader.abandon()
            self.reopen()
            return None
        reply = self.reader.next_reply()
        if reply is not None:
            self._silent = 0
            return self._ticks(reply)
        if self.clock() >= self._deadline:
            self._missed()
        return None

    def _missed(self) -> None:
        """The pending poll got no complete reply; as many in a row as the blocking path retries
        before it reopens may have been a power cycle, as a reopen may."""
        self.reader.abandon()
        self._late = True
        self._silent += 1
        if self._silent > self.retries:
            self._suspect = True

    @property
    def pending(self) -> bool:
        return self.reader.pending is not None

    # -- internals ------------------------------------------------------------------------------
    def _transact(self, command: p.Command) -> p.Reply:
        size = p.REPLY_LENGTH[command]
        for round_ in range(self.reopen_attempts + 1):
            if round_:
                self.reopen()
            try:
                for _ in range(self.retries + 1):
                    if self._late:
                        self._drain()
                    self._flush()
                    self._write(self.reader.request(command, self.clock()))
                    data = self._port.read(size)
                    self.reader.receive_data(data, self._arrival())
                    reply = self.reader.next_reply()
                    if reply is not None:
                        return reply
                    self.reader.abandon()
                    self._late = True
            except OSError:  # SerialException, or EIO from an ioctl on a vanished device
                self.reader.abandon()
                self._late = True
        raise EncoderTimeout(
            f"MD49 on {self.url} at {self.baudrate} baud: no complete {command.name} reply "
            f"within {self.timeout} s ({self.retries + 1} tries, {self.reopen_attempts} reopens); "
            f"{CHECK}"
        )

    def _ticks(self, reply: p.Reply) -> WheelTicks:
        latch = reply.t_request + p.request_length(reply.command) * byte_time(self.baudrate)
        left, right = reply.value  # type: ignore[misc]
        last = self._last
        flags = 0
        if last is None or self._rebaseline or not self._continues(last, left, right, latch):
            flags = DISCONTINUITY
            self.discontinuities += int(last is not None)
        self._rebaseline = self._suspect = False
        self._last = WheelTicks(
            stamp=reply.t_arrival,
            left=left,
            right=right,
            counter_bits=32,
            device_time=latch,
            flags=flags,
        )
        return self._last

    def _continues(self, last: WheelTicks, left: int, right: int, latch: float) -> bool:
        """Whether (left, right) at `latch` can follow `last` without a power cycle between."""
        dt = 0.0 if last.device_time is None else latch - last.device_time
        bound = self.margin * self.max_count_rate * max(dt, self.period)
        moved = max(abs(count_delta(left, last.left, 32)), abs(count_delta(right, last.right, 32)))
        if moved > bound:  # more than the wheels can turn: the counters restarted
            return False
        return not self._suspect or max(abs(left), abs(right)) > bound

    def _drain(self) -> None:
        """After a miss the rest of that reply may still be on its way (a slow link, bytes the
        device sent before a reopen): wait one timeout and drop what comes, so it is never read
        as the next reply — MD49 replies carry no sync to tell (reference §3.2)."""
        late = self._port.read(MAX_LATE_BYTES)
        self.reader.discard(len(late))
        self._late = False

    def _flush(self) -> None:
        """Drop what is waiting by reading it: pyserial's RFC 2217 `reset_input_buffer` waits
        for the server (≥ 50 ms a poll), and a byte arriving between `in_waiting` and a reset
        would be lost uncounted."""
        stale = self._port.in_waiting
        if stale:
            self._port.read(stale)
        self.reader.discard(stale)

    def _write(self, data: bytes) -> None:
        """Write; a vanished port is reopened once (raising EncoderDisconnected if it cannot be)."""
        try:
            self._port.write(data)
        except OSError:
            self.reopen()
            self._port.write(data)

    def _arrival(self) -> float:
        last = getattr(self._port, "last_arrival_time", None)
        return last() if last is not None else self.clock()
