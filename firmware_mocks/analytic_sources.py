"""Analytic sources for testing the mocks without a physics engine."""

from __future__ import annotations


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
