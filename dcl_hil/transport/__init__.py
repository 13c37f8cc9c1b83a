"""Byte transports shared by drivers, mocks and the emulator: UART timing, wrong-baud garbling,
the in-memory timed wire and the simulated clock used in lockstep, and the lockstep CAN bus
(`dcl_hil.transport.can_bus`, imported on its own: it needs python-can)."""

from dcl_hil.transport.uart import byte_time, resample
from dcl_hil.transport.wire import SimClock, TimedWire, WirePort, wire_pair

__all__ = ["SimClock", "TimedWire", "WirePort", "byte_time", "resample", "wire_pair"]
