"""A serial device on timed wires, seen by the host as a `WirePort` on a simulated clock.

`SerialLink.service(now)` is the one place where lockstep bytes move: host bytes that have arrived
go to the device, and what the device put on its UART goes onto the host-bound wire. The bench,
the tests and the benchmarks all wire their mocks through it.
"""

from __future__ import annotations

import math
import zlib

from dcl_hil.transport.wire import SimClock, WirePort, wire_pair

# device output queued on the host-bound line beyond this much line time is lost (counted), as a
# real UART's transmit FIFO overflows when a host asks faster than the answers can be sent
LINE_BACKLOG_S = 1.0


class SerialLink:
    """A device (`firmware_mocks.device.SerialDevice`) on two timed wires; `port` is the host end.

    `crc` is a running CRC-32 of every byte the device put on its wire: a cheap fingerprint for
    comparing runs byte for byte. `line_overrun_bytes` counts the device output that found more
    than `LINE_BACKLOG_S` of line time already queued and was lost.
    """

    def __init__(
        self,
        device,
        clock: SimClock,
        name: str,
        host_baudrate: int | None = None,
        *,
        timeout: float | None = 1.0,
    ) -> None:
        self.device = device
        self.tx, self.rx = wire_pair(host_baudrate or device.baudrate, device.baudrate)
        self.port = WirePort(
            self.rx, self.tx, clock, timeout=timeout, on_dtr=device.set_dtr, name=name
        )
        self.crc = 0
        self.line_overrun_bytes = 0
        self._next_ready = getattr(device, "next_ready", None)
        self.ready_at = -math.inf  # the device's `next_ready()` at the last service or `refresh`

    def host_bytes_arrived(self, now: float) -> bool:
        """Whether a host byte has fully arrived at the device by `now`."""
        return bool(self.tx.in_flight) and self.tx.next_arrival() <= now + 1e-9  # type: ignore[operator]

    def idle(self, now: float) -> bool:
        """True when `service(now)` would move nothing: no host byte arrived and, if the device
        tells when its next output is ready (`next_ready() -> float`), none is due by `now`.
        Devices without `next_ready` are never idle. The ready time is the one read at the last
        `service` or `refresh`: whoever feeds the device outside `service` calls `refresh`."""
        if self.ready_at <= now:
            return False
        return not self.tx.in_flight or self.tx.next_arrival() > now + 1e-9  # type: ignore[operator]

    def refresh(self) -> None:
        """Re-read when the device's next output is ready (it was fed outside `service`)."""
        next_ready = self._next_ready
        self.ready_at = -math.inf if next_ready is None else next_ready()

    def service(self, now: float) -> None:
        data = self.tx.receive(now) if self.tx.in_flight else b""
        if data:
            self.device.receive(data, self.tx.last_arrival)
        for t_ready, chunk in self.device.transmit(now):
            if self.rx.line_free_at - t_ready > LINE_BACKLOG_S:
                self.line_overrun_bytes += len(chunk)
                continue
            self.rx.send(chunk, t_ready)
            self.crc = zlib.crc32(chunk, self.crc)
        if self._next_ready is not None:
            self.ready_at = self._next_ready()


def lockstep_port(
    device,
    *,
    host_baudrate: int | None = None,
    step: float = 1e-3,
    timeout: float | None = 1.0,
    name: str = "lockstep",
) -> WirePort:
    """A `WirePort` to `device` on its own `SimClock` (`port.clock`), serviced at every advance."""
    clock = SimClock(step=step)
    link = SerialLink(device, clock, name, host_baudrate, timeout=timeout)
    clock.add_ticker(link.service)
    return link.port
