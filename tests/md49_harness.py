"""Lockstep wiring of a SerialDevice to a host WirePort, for the MD49 tests."""

from __future__ import annotations

from dcl_hil.transport import SimClock, WirePort, wire_pair


def lockstep(device, *, host_baud: int = 38400, step: float = 1e-4, timeout: float = 0.05):
    """(clock, port): every clock advance moves host bytes into `device` and its replies back."""
    clock = SimClock(step)
    to_device, to_host = wire_pair(host_baud, device.baudrate)
    port = WirePort(to_host, to_device, clock, timeout=timeout, name="md49-wire")

    def tick(now: float) -> None:
        data = to_device.receive(now)
        if data:
            device.receive(data, to_device.last_arrival)
        for t_ready, chunk in device.transmit(now):
            to_host.send(chunk, t_ready)

    clock.add_ticker(tick)
    return clock, port


class StaticWheels:
    """A WheelSource holding both wheels at fixed angles (settable)."""

    def __init__(self, left: float = 0.0, right: float = 0.0) -> None:
        self.angles = (left, right)

    def wheel_angles(self, t: float) -> tuple[float, float]:
        return self.angles
