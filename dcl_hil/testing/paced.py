"""A serial line to an in-process device, paced at the baud rate: the sans-I/O core of `hil://`.

`PacedLine(device)` is both directions of a UART between a host and a `SerialDevice`, driven with
explicit times (`hil://` passes the wall clock since the port was created):

- host bytes written at t reach the device when their last bit has crossed the line at the host's
  baud rate (`TimedWire`), garbled by `uart.resample` if the host's rate is not the device's;
- what the device puts on its UART crosses the line at the device's rate and becomes readable when
  its last bit has arrived, garbled if the host listens at another rate;
- the host's input buffer holds `INPUT_BUFFER` bytes (what a Linux tty keeps): a host
  that stops reading loses what comes after, counted in `stats()["overrun_bytes"]`;
- the device hears each host byte at its arrival time, and is asked for its output at least every
  `step` (`STEP_S`) of device time however long the host waits between calls (the lidar mock's
  bearings need one call per revolution).
"""

from __future__ import annotations

import collections
from collections.abc import Callable

from dcl_hil.transport.lockstep import LINE_BACKLOG_S
from dcl_hil.transport.wire import TimedWire
from firmware_mocks.device import SerialDevice

INPUT_BUFFER = 65536  # bytes a host's tty holds unread (Linux: 64 KiB of flip buffers, then loss)
STEP_S = 0.05  # longest device-time step between `transmit` calls


class PacedLine:
    """A host's view of `device` through a UART whose host side runs at `baudrate`."""

    def __init__(
        self,
        device: SerialDevice,
        baudrate: int | None = None,
        *,
        t: float = 0.0,
        step: float = STEP_S,
        tick: Callable[[float], None] | None = None,
    ) -> None:
        self.device = device
        self.step = step
        self.tick = tick  # called after each step with its time (e.g. wheels following the board)
        host = device.baudrate if baudrate is None else baudrate
        self._to_device = TimedWire(host, receiver_baudrate=device.baudrate)
        self._to_host = TimedWire(device.baudrate, receiver_baudrate=host)
        self._buffer = bytearray()
        self._t = t
        self.connected = True  # False: the port is closed, what the device sends is lost
        self.counters: collections.Counter[str] = collections.Counter()

    @property
    def baudrate(self) -> int:
        return self._to_host.receiver_baudrate

    @property
    def now(self) -> float:
        """The time everything has been exchanged up to."""
        return self._t

    def set_baudrate(self, baudrate: int, t: float) -> None:
        """The host's UART changes rate at `t` (bytes already on the line keep their rate)."""
        self.advance(t)
        self._to_device.baudrate = baudrate
        self._to_host.receiver_baudrate = baudrate

    def write(self, data: bytes, t: float) -> float:
        """The host writes `data` at `t`; return when its last byte reaches the device."""
        self.advance(t)
        self.counters["bytes_from_host"] += len(data)
        return self._to_device.send(bytes(data), self._t)

    def set_dtr(self, level: bool, t: float) -> None:
        self.advance(t)
        self.device.set_dtr(level, self._t)

    def advance(self, t: float) -> None:
        """Exchange everything due by `t` (times before the last one count as the last one)."""
        while self._t < t:
            end = min(self._t + self.step, t)
            host_byte = self._to_device.next_arrival()  # the device hears each byte on time
            early = host_byte is not None and self._t < host_byte < end
            self._step(host_byte if early else end)

    def _step(self, t: float) -> None:
        arrived = self._to_device.receive(t)
        if arrived:
            self.device.receive(arrived, self._to_device.last_arrival)
        chunks = self.device.transmit(t)
        self._t = t
        if self.tick is not None:
            self.tick(t)
        if not self.connected:
            self._to_host.clear()
            return
        for t_ready, data in chunks:
            if self._to_host.line_free_at - t_ready > LINE_BACKLOG_S:
                self.counters["line_overrun_bytes"] += len(data)  # more than the line carries
                continue
            self._to_host.send(data, t_ready)
        due = self._to_host.receive(t)
        room = INPUT_BUFFER - len(self._buffer)
        self._buffer += due[:room]
        self.counters["bytes_to_host"] += min(len(due), room)
        self.counters["overrun_bytes"] += max(len(due) - room, 0)

    def read(self, size: int) -> bytes:
        """Up to `size` bytes that have arrived (call `advance` first)."""
        out = bytes(self._buffer[:size])
        del self._buffer[:size]
        return out

    @property
    def in_waiting(self) -> int:
        return len(self._buffer)

    @property
    def out_waiting(self) -> int:
        """Host bytes still on their way to the device."""
        return self._to_device.pending()

    def next_arrival(self) -> float | None:
        """When the next byte in flight to the host arrives (None: nothing in flight)."""
        return self._to_host.next_arrival()

    def drained_at(self) -> float:
        """When the last host byte written so far reaches the device."""
        return self._to_device.line_free_at

    def reset_input(self) -> None:
        """Discard what has arrived (bytes still on the line arrive later, as on a UART)."""
        self.counters["discarded_input_bytes"] += len(self._buffer)
        self._buffer.clear()

    def reset_output(self) -> None:
        """Abort host bytes not yet on their way to the device."""
        self.counters["discarded_output_bytes"] += self._to_device.pending()
        self._to_device.clear()

    def disconnect(self) -> None:
        """The host closes its port: buffered and in-flight bytes are gone."""
        self._buffer.clear()
        self._to_host.clear()
        self._to_device.clear()
        self.connected = False

    def stats(self) -> dict[str, int]:
        keys = (
            "bytes_to_host",
            "bytes_from_host",
            "overrun_bytes",
            "line_overrun_bytes",
            "discarded_input_bytes",
            "discarded_output_bytes",
        )
        return {k: self.counters[k] for k in keys}
