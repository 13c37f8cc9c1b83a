"""Lockstep wiring of a SerialDevice to a host WirePort, for the MD49 tests."""

from __future__ import annotations

from dcl_hil.transport.lockstep import lockstep_port


def lockstep(device, *, host_baud: int = 38400, step: float = 1e-4, timeout: float = 0.05):
    """(clock, port): every clock advance moves host bytes into `device` and its replies back."""
    port = lockstep_port(
        device, host_baudrate=host_baud, step=step, timeout=timeout, name="md49-wire"
    )
    return port.clock, port


class StaticWheels:
    """A WheelSource holding both wheels at fixed angles (settable)."""

    def __init__(self, left: float = 0.0, right: float = 0.0) -> None:
        self.angles = (left, right)

    def wheel_angles(self, t: float) -> tuple[float, float]:
        return self.angles
