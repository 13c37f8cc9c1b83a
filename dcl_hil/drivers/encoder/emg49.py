"""EMG49 wheel geometry and tick → odometry, shared by the MD49 and CAN drivers.

Conventions (binding for the drivers, the mocks and the emulator):

- `WheelTicks.left` / `.right` are the device's two channels exactly as reported: MD49 encoder 1 /
  encoder 2, CAN `left_count` / `right_count`. `Emg49Geometry.swap` says channel 1 is the *right*
  wheel; `left_sign` / `right_sign` (±1) are applied after the swap so that a positive count delta
  means that wheel rolled the robot forward. Defaults: channel 1 = left, both +1.
- Body frame REP 103: x forward, y left, θ counter-clockwise. v = (ΔR + ΔL)/2 / Δt and
  ω = (ΔR − ΔL)/b / Δt, so a faster right wheel turns the robot left (ω > 0).
- Deltas are modular in the counter width (`count_delta`), so wrap at ±2**31 (MD49) or ±2**23 (CAN)
  is invisible. A sample flagged `DISCONTINUITY` (counter reset, reconnect, node reboot)
  re-baselines instead of producing a delta.
- Δt is taken between latch times (`device_time`) when both samples carry one, else between stamps.
- The pose integrates the exact arc, falling back to the midpoint rule when |Δθ| < 1e-6 (ROS 2).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

from dcl_hil.errors import ConfigError
from dcl_hil.samples import Odometry, WheelTicks

COUNTS_PER_REV = 980  # EMG49 vendor figure, per output-shaft turn
WHEEL_DIAMETER = 0.125  # "Wheel 125" [m]
EXACT_ARC_MIN_DTHETA = 1e-6

# WheelTicks.flags: bits 0..3 mirror the CAN node's error byte (can_codec.FLAG_*); a driver sets
# DISCONTINUITY on the first sample after a counter reset, reconnect or reboot.
DISCONTINUITY = 0x100


def count_delta(new: int, old: int, bits: int) -> int:
    """Signed change between two `bits`-wide counter readings (modular, |d| < 2**(bits-1))."""
    half = 1 << (bits - 1)
    return ((new - old + half) % (1 << bits)) - half


def odometry_step(
    x: float, y: float, theta: float, ds: float, dtheta: float
) -> tuple[float, float, float]:
    """Pose after the wheels rolled `ds` along a constant-curvature arc turning by `dtheta`.

    ROS 2's odometry rule (midpoint below |dθ| = 1e-6), on plain floats. Not the estimator's
    `sync.integrate_arc`, which moves a pose array at (v, ω) for a signed time with its own
    midpoint threshold: sharing one would change the bytes of either.
    """
    if abs(dtheta) < EXACT_ARC_MIN_DTHETA:
        heading = theta + 0.5 * dtheta
        return x + ds * math.cos(heading), y + ds * math.sin(heading), theta + dtheta
    r = ds / dtheta
    return (
        x + r * (math.sin(theta + dtheta) - math.sin(theta)),
        y - r * (math.cos(theta + dtheta) - math.cos(theta)),
        theta + dtheta,
    )


def _positive_length(value: object) -> bool:
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    return number and math.isfinite(value) and value > 0  # type: ignore[arg-type, operator]


@dataclass(frozen=True, slots=True)
class Emg49Geometry:
    """Wheel and drive geometry. `track_width` [m] has no default: it belongs to the robot.

    `left_diameter` / `right_diameter` [m] default to `wheel_diameter` (UMBmark E_d correction).
    """

    track_width: float
    counts_per_rev: int = COUNTS_PER_REV
    wheel_diameter: float = WHEEL_DIAMETER
    left_diameter: float | None = None
    right_diameter: float | None = None
    swap: bool = False
    left_sign: int = 1
    right_sign: int = 1

    def __post_init__(self) -> None:
        for name in ("track_width", "wheel_diameter", "left_diameter", "right_diameter"):
            value = getattr(self, name)
            if value is not None and not _positive_length(value):
                raise ConfigError(name, f"must be a positive length in metres, got {value!r}")
        cpr = self.counts_per_rev
        if not isinstance(cpr, int) or isinstance(cpr, bool) or cpr <= 0:
            raise ConfigError(
                "counts_per_rev",
                f"must be a positive integer (980 for the EMG49), got {self.counts_per_rev!r}",
            )
        for name in ("left_sign", "right_sign"):
            if getattr(self, name) not in (1, -1):
                raise ConfigError(name, f"must be 1 or -1, got {getattr(self, name)!r}")

    @classmethod
    def from_config(cls, config: Mapping[str, object]) -> Emg49Geometry:
        """Build from a config mapping; unknown keys are a ConfigError naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(config) - known)
        if unknown:
            raise ConfigError(unknown[0], f"unknown encoder setting; allowed: {sorted(known)}")
        if "track_width" not in config:
            raise ConfigError("track_width", "required (wheel contact separation in metres)")
        return cls(**config)  # type: ignore[arg-type]

    @property
    def meters_per_count(self) -> tuple[float, float]:
        """(left, right) rim distance per count: π·D/CPR."""
        left = self.left_diameter or self.wheel_diameter
        right = self.right_diameter or self.wheel_diameter
        return math.pi * left / self.counts_per_rev, math.pi * right / self.counts_per_rev

    def wheel_deltas(self, d1: int, d2: int) -> tuple[int, int]:
        """Channel deltas (device order) → (left, right) count deltas, positive forward."""
        left, right = (d2, d1) if self.swap else (d1, d2)
        return self.left_sign * left, self.right_sign * right


class Odometer:
    """Consumes `WheelTicks` in order and yields `Odometry` (None for a baseline sample).

    Counters: `baselines` (first sample, discontinuities), `rejected` (Δt ≤ 0: the sample is ignored
    and its movement rolls into the next delta).
    """

    def __init__(
        self, geometry: Emg49Geometry, x: float = 0.0, y: float = 0.0, theta: float = 0.0
    ) -> None:
        self.geometry = geometry
        self._per_count = geometry.meters_per_count  # the geometry is frozen: once, not per sample
        self.x, self.y, self.theta = x, y, theta
        self._last: WheelTicks | None = None
        self.baselines = 0
        self.rejected = 0

    def update(self, ticks: WheelTicks) -> Odometry | None:
        last = self._last
        if last is None or ticks.flags & DISCONTINUITY or ticks.counter_bits != last.counter_bits:
            self._last = ticks
            self.baselines += 1
            return None
        if ticks.device_time is not None and last.device_time is not None:
            dt = ticks.device_time - last.device_time
        else:
            dt = ticks.stamp - last.stamp
        if not dt > 0:
            self.rejected += 1
            return None
        bits = ticks.counter_bits
        dl, dr = self.geometry.wheel_deltas(
            count_delta(ticks.left, last.left, bits), count_delta(ticks.right, last.right, bits)
        )
        cl, cr = self._per_count
        ds = 0.5 * (cr * dr + cl * dl)
        dtheta = (cr * dr - cl * dl) / self.geometry.track_width
        self.x, self.y, self.theta = odometry_step(self.x, self.y, self.theta, ds, dtheta)
        self._last = ticks
        t = ticks.device_time if ticks.device_time is not None else ticks.stamp
        return Odometry(t=t, dt=dt, v=ds / dt, w=dtheta / dt, x=self.x, y=self.y, theta=self.theta)
