"""The lockstep transport: a simulated clock and UART wires whose bytes arrive at the line rate.

A `TimedWire` is one direction of a serial line. Every byte handed to it at time t arrives at
max(t, end of the previous byte) + 10/baud, so a wire never carries more than the line allows.
`WirePort` gives a driver the pyserial surface it uses (read/write/in_waiting/reset_input_buffer/
dtr/baudrate/timeout/close) over two wires; a read that must wait advances the `SimClock`
instead of sleeping, so a blocking driver runs unchanged in a single-threaded simulation.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from dcl_hil.transport.uart import byte_time, resample


class SimClock:
    """Simulated time. Tickers are called with the new time after every advance."""

    def __init__(self, step: float = 1.0 / 240.0, start: float = 0.0) -> None:
        if step <= 0:
            raise ValueError(f"step must be > 0 s, got {step!r}")
        self.step = step
        self.now = start
        self._tickers: list[Callable[[float], None]] = []

    def add_ticker(self, ticker: Callable[[float], None]) -> None:
        self._tickers.append(ticker)

    def advance(self, dt: float | None = None) -> float:
        self.now += self.step if dt is None else dt
        for ticker in self._tickers:
            ticker(self.now)
        return self.now

    def run_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Advance until `done()` or `timeout` simulated seconds pass; return `done()`."""
        deadline = self.now + timeout
        while not done():
            if self.now >= deadline:
                return False
            self.advance(min(self.step, max(deadline - self.now, 1e-12)))
        return True


class TimedWire:
    """One direction of a UART line with byte arrival times from the sender's baud rate.

    If the receiver is set to another rate (`receiver_baudrate`), it gets what a mismatched UART
    would decode (`uart.resample`), spread over the same wire time.
    """

    def __init__(self, baudrate: int, *, receiver_baudrate: int | None = None) -> None:
        self.baudrate = baudrate
        self.receiver_baudrate = baudrate if receiver_baudrate is None else receiver_baudrate
        # chunks: (payload, time the first byte starts, seconds per delivered byte); `in_flight`
        # is the same deque, for callers that only ask whether it is empty (every physics step)
        self._chunks: deque[tuple[bytes, float, float]] = deque()
        self.in_flight = self._chunks
        self._head_taken = 0
        self._line_free = float("-inf")
        self.bytes_sent = 0
        self.last_arrival = float("nan")

    def send(self, data: bytes, t: float) -> float:
        """Queue `data` handed to the UART at `t`; return the arrival time of its last byte."""
        if not data:
            return self._line_free
        start = max(t, self._line_free)
        duration = len(data) * byte_time(self.baudrate)
        self._line_free = start + duration
        self.bytes_sent += len(data)
        if self.baudrate == self.receiver_baudrate:
            delivered = bytes(data)  # (what `resample` returns for equal rates)
        else:
            delivered = resample(data, self.baudrate, self.receiver_baudrate)
        if delivered:
            self._chunks.append((delivered, start, duration / len(delivered)))
        return self._line_free

    @property
    def line_free_at(self) -> float:
        """When the last queued byte finishes arriving."""
        return self._line_free

    def next_arrival(self) -> float | None:
        """Arrival time of the next undelivered byte, or None if nothing is in flight."""
        if not self._chunks:
            return None
        _, start, per_byte = self._chunks[0]
        return start + (self._head_taken + 1) * per_byte

    def receive(self, now: float) -> bytes:
        """Every byte that has fully arrived by `now`, in order."""
        if not self._chunks:
            return b""
        out = bytearray()
        while self._chunks:
            data, start, per_byte = self._chunks[0]
            arrived = min(len(data), int((now - start) / per_byte + 1e-9))
            if arrived <= self._head_taken:
                break
            out += data[self._head_taken : arrived]
            self.last_arrival = start + arrived * per_byte
            if arrived < len(data):
                self._head_taken = arrived
                break
            self._chunks.popleft()
            self._head_taken = 0
        return bytes(out)

    def pending(self) -> int:
        """Bytes queued but not yet received."""
        return sum(len(c[0]) for c in self._chunks) - self._head_taken

    def clear(self) -> None:
        """Drop everything in flight (a device reset or a cable pulled)."""
        self._chunks.clear()
        self._head_taken = 0


def wire_pair(host_baud: int, device_baud: int) -> tuple[TimedWire, TimedWire]:
    """(host→device, device→host) wires between a host UART and a device UART."""
    return (
        TimedWire(host_baud, receiver_baudrate=device_baud),
        TimedWire(device_baud, receiver_baudrate=host_baud),
    )


class WirePort:
    """The pyserial subset drivers use, over timed wires and a simulated clock.

    `rx` carries device→host bytes, `tx` host→device bytes. `last_arrival_time()` is the arrival
    time of the last byte `read` returned, the timestamp a driver gives its samples in lockstep.
    """

    def __init__(
        self,
        rx: TimedWire,
        tx: TimedWire,
        clock: SimClock,
        *,
        timeout: float | None = 1.0,
        on_dtr: Callable[[bool, float], None] | None = None,
        name: str = "wire",
    ) -> None:
        self.rx, self.tx, self.clock = rx, tx, clock
        self.timeout = timeout
        self.name = self.port = name
        self._on_dtr = on_dtr
        self._dtr = True
        self._buffer = bytearray()
        self._newest_arrival = float("nan")
        self.is_open = True

    # -- pyserial surface -------------------------------------------------------------------
    @property
    def baudrate(self) -> int:
        return self.tx.baudrate

    @baudrate.setter
    def baudrate(self, value: int) -> None:
        self.tx.baudrate = value
        self.rx.receiver_baudrate = value

    @property
    def dtr(self) -> bool:
        return self._dtr

    @dtr.setter
    def dtr(self, level: bool) -> None:
        self._dtr = bool(level)
        if self._on_dtr is not None:
            self._on_dtr(self._dtr, self.clock.now)

    @property
    def in_waiting(self) -> int:
        self._pull()
        return len(self._buffer)

    def read(self, size: int = 1) -> bytes:
        """Up to `size` bytes; waits (advancing simulated time) at most `timeout` seconds."""
        if not self._buffer:  # what arrived may be the answer as it is, without buffering
            data = self.rx.receive(self.clock.now) if self.rx.in_flight else b""
            if data:
                self._newest_arrival = self.rx.last_arrival
                if len(data) == size or (self.timeout == 0 and len(data) < size):
                    return data
                self._buffer += data
            elif self.timeout == 0:
                return b""
        self._pull()
        if len(self._buffer) < size and self.timeout != 0:
            limit = 3600.0 if self.timeout is None else self.timeout

            def enough() -> bool:
                self._pull()
                return len(self._buffer) >= size

            self.clock.run_until(enough, limit)
        out = bytes(self._buffer[:size])
        del self._buffer[:size]
        return out

    def write(self, data: bytes) -> int:
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise TypeError(f"write() needs bytes, got {type(data).__name__}")
        self.tx.send(bytes(data), self.clock.now)
        return len(data)

    def reset_input_buffer(self) -> None:
        self._pull()
        self._buffer.clear()

    def reset_output_buffer(self) -> None:
        """Nothing is buffered host-side: bytes are on the wire as soon as they are written."""

    def flush(self) -> None:
        """Writes complete immediately on a timed wire."""

    def close(self) -> None:
        self.is_open = False

    def open(self) -> None:
        self.is_open = True

    def __enter__(self) -> WirePort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- timing -----------------------------------------------------------------------------
    def last_arrival_time(self) -> float:
        """Arrival time of the newest byte taken off the wire (simulated clock)."""
        return self._newest_arrival

    def _pull(self) -> None:
        data = self.rx.receive(self.clock.now)
        if data:
            self._buffer += data
            self._newest_arrival = self.rx.last_arrival
