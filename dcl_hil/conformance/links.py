"""The I/O half of a conformance run: carry out `Exchange`s on a serial port, listen on a CAN bus.

`PortLink` works over anything with the pyserial surface (`read`, `write`, `in_waiting`,
`reset_input_buffer`, a fixed `timeout`): a port from `serial.serial_for_url` (a device path, a
pty, `rfc2217://`, `socket://`) on the monotonic clock, or a lockstep `WirePort` on its simulated
clock, where a read that waits advances simulated time. The port's timeout is set once, at open:
changing it on an RFC 2217 port renegotiates the line settings with the server every time, and
stale input is discarded by reading it, as `reset_input_buffer` there waits for the server.

`BusLink` collects frames from any python-can bus for a while; in lockstep, where `recv` never
blocks, an `advance(dt)` callable moves the simulated clock instead.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any

import can
import serial

from dcl_hil.conformance.probe import Capture, Exchange, LinkLost
from dcl_hil.transport.wire import WirePort

POLL = 0.005  # s: the port's read timeout, so a listen ends within this of its deadline


class PortLink:
    """Exchanges over an open port (see module docstring)."""

    def __init__(
        self,
        port: Any,
        *,
        clock: Callable[[], float] = time.monotonic,
        arrival: Callable[[], float] | None = None,
    ) -> None:
        self.port = port
        self.clock = clock
        self._arrival = arrival or clock

    @classmethod
    def open(cls, url: str, baudrate: int) -> PortLink:
        """Open `url` at `baudrate` (8N1) and clear DTR, as the Slamtec SDK does on open.

        A pty has no modem lines (errno 25), an A2 ignores DTR, and an A1-style adapter needs it
        cleared to spin: the error is ignored. Raises `ValueError` for a malformed URL and
        `serial.SerialException` when the port cannot be opened.
        """
        port = serial.serial_for_url(url, baudrate=baudrate, timeout=POLL)
        with contextlib.suppress(OSError, serial.SerialException):
            port.dtr = False
        return cls(port)

    @classmethod
    def wire(cls, port: WirePort) -> PortLink:
        """Over a lockstep `WirePort`: its simulated clock, and each byte's exact arrival time."""
        return cls(port, clock=lambda: port.clock.now, arrival=port.last_arrival_time)

    def exchange(self, ex: Exchange) -> Capture:
        port = self.port
        try:
            if ex.flush:  # what has arrived is stale; (RFC 2217's purge costs a 50 ms poll)
                while waiting := port.in_waiting:
                    port.read(waiting)
            t_write = self.clock()
            if ex.send:
                port.write(ex.send)
            deadline = t_write + ex.timeout
            chunks: list[tuple[float, bytes]] = []
            received = bytearray()
            finished = ex.done is None
            last = t_write
            while (now := self.clock()) < deadline and not (ex.quiet and now - last >= ex.quiet):
                data = port.read(max(1, port.in_waiting))
                if not data:
                    continue
                last = self._arrival()
                chunks.append((last, data))
                received += data
                if not finished and ex.done(bytes(received)):  # type: ignore[misc]
                    finished = True
                    deadline = min(deadline, self.clock() + ex.grace)
        except (OSError, serial.SerialException) as exc:
            raise LinkLost(f"{getattr(port, 'name', port)!s}: {exc}") from exc
        return Capture(t_write, tuple(chunks), self.clock())

    def close(self) -> None:
        with contextlib.suppress(OSError, serial.SerialException):
            self.port.close()


class BusLink:
    """Frames received on `bus` (their own timestamps where the bus sets them)."""

    def __init__(
        self,
        bus: can.BusABC,
        *,
        clock: Callable[[], float] = time.monotonic,
        advance: Callable[[float], object] | None = None,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self._advance = advance

    def listen(self, duration: float) -> list[can.Message]:
        """Every frame received for `duration` s, each with a timestamp (bus's, else arrival)."""
        end = self.clock() + duration
        frames: list[can.Message] = []
        while (remaining := end - self.clock()) > 0:
            try:
                msg = self.bus.recv(0.0 if self._advance else min(remaining, 0.05))
            except can.CanError as exc:
                raise LinkLost(f"{self.bus.channel_info}: {exc}") from exc
            if msg is None:
                if self._advance is not None:
                    self._advance(min(remaining, 0.001))
                continue
            if not msg.timestamp:
                msg.timestamp = self.clock()
            frames.append(msg)
        return frames
