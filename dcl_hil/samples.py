"""Typed, timestamped samples that cross the driver → estimator boundary.

Drivers produce these; the estimator consumes them. Neither side knows how the other is built.
Times are seconds on the host clock (simulated in lockstep, monotonic in real time): `stamp` is
the arrival time of the sample's last byte, as DESIGN.md prescribes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Scan:
    """One lidar revolution in the sensor frame (REP 103: x forward, y left, angles CCW).

    `angle` [rad], `range` [m] (0.0 where the device reported no return), `quality` (device units)
    and `t` [s, host clock, per point] are equal-length numpy arrays in measurement order.
    """

    stamp: float
    angle: np.ndarray
    range: np.ndarray
    quality: np.ndarray
    t: np.ndarray
    mode: str = ""
    rejected_bytes: int = 0

    @property
    def valid(self) -> np.ndarray:
        """Mask of points with a return."""
        return self.range > 0.0

    @property
    def frequency_hz(self) -> float:
        """Rotation frequency implied by this revolution's first and last point times."""
        n = len(self.t)
        if n < 2 or self.t[-1] <= self.t[0]:
            return 0.0
        return (n - 1) / n / float(self.t[-1] - self.t[0])


@dataclass(frozen=True, slots=True)
class WheelTicks:
    """Both wheel counters latched together, as the device reported them.

    Counts are the raw device values (wrapping at `counter_bits`); turning them into distance is
    `drivers.encoder.emg49`'s job. `device_time` is the latch time where the protocol carries one.
    """

    stamp: float
    left: int
    right: int
    counter_bits: int
    seq: int | None = None
    device_time: float | None = None
    latch_age: float = 0.0
    flags: int = 0


@dataclass(frozen=True, slots=True)
class Odometry:
    """Wheel odometry between two tick samples: body velocities and the integrated pose.

    `v` [m/s] and `w` [rad/s] are the mean velocities over (t - dt, t]; x, y, theta the pose in the
    odometry frame at t.
    """

    t: float
    dt: float
    v: float
    w: float
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
