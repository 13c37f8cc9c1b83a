"""Analytic sources for testing the mocks without a physics engine: what a sensor sees in a
closed-form world. Each class is self-contained and satisfies one protocol of
`firmware_mocks.device`.
"""

from __future__ import annotations

import numpy as np


class AnalyticWheels:
    """`WheelSource` with piecewise-constant wheel rates, integrated exactly.

    Angles are output-shaft radians, positive rolling the robot forward. `set_rates(t, left, right)`
    changes the rates from `t` on (e.g. to follow `MD49Board.wheel_speed_targets`); queries must
    not go back before the last change.
    """

    def __init__(self, left_rate: float = 0.0, right_rate: float = 0.0, t0: float = 0.0) -> None:
        self._t0 = t0
        self._base = (0.0, 0.0)
        self.rates = (float(left_rate), float(right_rate))

    @classmethod
    def from_rim_speeds(
        cls, left: float, right: float, diameter: float = 0.125, t0: float = 0.0
    ) -> AnalyticWheels:
        """Wheels whose rims move at `left`/`right` m/s (rate = v / radius)."""
        r = 0.5 * diameter
        return cls(left / r, right / r, t0)

    def wheel_angles(self, t: float) -> tuple[float, float]:
        dt = t - self._t0
        return self._base[0] + self.rates[0] * dt, self._base[1] + self.rates[1] * dt

    def set_rates(self, t: float, left: float, right: float) -> None:
        if t < self._t0:
            raise ValueError(f"rate change at t={t!r} is before the last one at {self._t0!r}")
        self._base = self.wheel_angles(t)
        self._t0 = t
        self.rates = (float(left), float(right))


class RectangularRoom:
    """A `RangeSource`: a lidar at a fixed pose inside an empty W × H rectangular room.

    The room spans [0, W] × [0, H] metres in the world frame (REP 103: x east, y north, angles
    CCW); the sensor sits at (x, y) with heading θ. A device angle `angle_cw` (clockwise from the
    sensor's forward axis) looks along the world bearing θ − angle_cw. `quality` is returned for
    every hit (device units 0..63; real A-series units report ≈ 15 on walls).
    """

    def __init__(
        self,
        width: float = 6.0,
        height: float = 4.0,
        pose: tuple[float, float, float] | None = None,
        *,
        quality: int = 15,
    ) -> None:
        if width <= 0 or height <= 0:
            raise ValueError(f"room must be positive, got {width!r} x {height!r} m")
        x, y, theta = (width / 2, height / 2, 0.0) if pose is None else pose
        if not (0 < x < width and 0 < y < height):
            raise ValueError(f"pose ({x!r}, {y!r}) is outside the {width} x {height} m room")
        self.width, self.height = float(width), float(height)
        self.x, self.y, self.theta = float(x), float(y), float(theta)
        self.quality = int(quality)

    def distance(self, bearing_world: np.ndarray) -> np.ndarray:
        """Exact distance [m] to the first wall along world bearings (CCW radians)."""
        c, s = np.cos(bearing_world), np.sin(bearing_world)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(c > 0, (self.width - self.x) / c, np.where(c < 0, -self.x / c, np.inf))
            ty = np.where(s > 0, (self.height - self.y) / s, np.where(s < 0, -self.y / s, np.inf))
        return np.minimum(tx, ty)

    def ranges(self, t: np.ndarray, angle_cw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = self.distance(self.theta - np.asarray(angle_cw, float))
        return d, np.full(d.shape, self.quality, np.int64)
