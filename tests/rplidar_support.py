"""Test helpers for the RPLIDAR tests: a mock on a lockstep `WirePort`, stream mutations."""

from __future__ import annotations

from dcl_hil.transport import WirePort
from dcl_hil.transport.lockstep import lockstep_port
from firmware_mocks.analytic_sources import RectangularRoom
from firmware_mocks.rplidar_a2 import RplidarA2

ROOM = RectangularRoom(6.0, 4.0, (2.5, 1.5, 0.3))


def lockstep(device: RplidarA2, host_baud: int = 115200, step: float = 0.002) -> WirePort:
    """A `WirePort` to `device`; every clock advance moves bytes both ways at line rate."""
    return lockstep_port(device, host_baudrate=host_baud, step=step, name="lockstep-lidar")


def mutated(data: bytes, mutations) -> bytes:
    """`data` with each (position, value, op) applied in turn: "x" flips bits (XOR with value,
    or 1), "d" deletes a byte, anything else inserts `value`; positions wrap to the length."""
    out = bytearray(data)
    for pos, value, op in mutations:
        p = pos % (len(out) + 1)
        if op == "x" and p < len(out):
            out[p] ^= value or 1
        elif op == "d" and p < len(out):
            del out[p]
        else:
            out.insert(p, value)
    return bytes(out)
