"""Test helpers for the RPLIDAR tests: a mock wired to a `WirePort` in lockstep."""

from __future__ import annotations

from dcl_hil.transport import SimClock, WirePort, wire_pair
from firmware_mocks.analytic_sources import RectangularRoom
from firmware_mocks.rplidar_a2 import RplidarA2

ROOM = RectangularRoom(6.0, 4.0, (2.5, 1.5, 0.3))


def lockstep(device: RplidarA2, host_baud: int = 115200, step: float = 0.002) -> WirePort:
    """A `WirePort` to `device`; every clock advance moves bytes both ways at line rate."""
    clock = SimClock(step=step)
    to_dev, to_host = wire_pair(host_baud, device.baudrate)

    def tick(now: float) -> None:
        data = to_dev.receive(now)
        if data:
            device.receive(data, to_dev.last_arrival)
        for t_ready, chunk in device.transmit(now):
            to_host.send(chunk, t_ready)

    clock.add_ticker(tick)
    return WirePort(to_host, to_dev, clock, on_dtr=device.set_dtr, name="lockstep-lidar")
