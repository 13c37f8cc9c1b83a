"""The interfaces every firmware mock is written against.

A serial mock is driven with explicit times (no clock reads, no sleeps, no threads): the
transport gives it the host's bytes with `receive`, asks it with `transmit` what it has put on its
UART by now, and forwards modem lines with `set_dtr`. The same object then serves a lockstep
`TimedWire`, a pty or RFC 2217 in real time.

Sources are what the world supplies: ranges along lidar rays and unwrapped wheel angles.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class SerialDevice(Protocol):
    """A device on a UART (8N1)."""

    baudrate: int

    def receive(self, data: bytes, t: float) -> None:
        """Host bytes whose last byte arrived at `t` (garbled already if the baud rates differ)."""

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        """Chunks the device hands to its UART up to time `t`, each with the time it was ready.

        Ready times are non-decreasing and ≤ t; the wire adds the line time of every byte.
        """

    def set_dtr(self, level: bool, t: float) -> None:
        """The host's DTR line changed (only transports with modem lines call this)."""


@runtime_checkable
class RangeSource(Protocol):
    """What a lidar sees: one range per ray.

    Angles are in the device convention: radians, clockwise seen from above, 0 along the sensor's
    forward axis (the Slamtec convention; REP 103 bearing = −angle). Times are seconds on the same
    clock as the mock, one per ray, so a moving sensor can cast each ray from its pose at that time.
    """

    def ranges(self, t: np.ndarray, angle_cw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance [m], quality 0..63) per ray; distance 0 means no return."""


@runtime_checkable
class WheelSource(Protocol):
    """What an encoder sees: the unwrapped output-shaft angle of each wheel."""

    def wheel_angles(self, t: float) -> tuple[float, float]:
        """(left, right) cumulative angles [rad] at time `t`, positive driving the robot forward."""
