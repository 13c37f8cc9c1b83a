"""Time-stamped inputs every team method consumes (`TeamMethod.process`), and its configuration.

Robots are identified by integer ids (MRCLAM uses 1–5); landmarks by integer ids into
`FilterConfig.landmarks`. Covariances `R` are 2×2 over (range [m], bearing [rad]).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.models import ProcessNoise

# χ²₂(0.99): the innovation gate of estimation.md §6.5 / §9.6.
CHI2_2_99 = 9.21034037197618


@dataclass(frozen=True, slots=True)
class OdometryInput:
    """Body velocities of `robot` at time t (see `FilterConfig.input_mode` for their meaning)."""

    robot: int
    t: float
    v: float
    w: float


@dataclass(frozen=True, slots=True)
class LandmarkObservation:
    """`robot` measured range and bearing (its body frame) to static landmark `landmark` at t."""

    robot: int
    t: float
    landmark: int
    range: float
    bearing: float
    R: np.ndarray


@dataclass(frozen=True, slots=True)
class RobotObservation:
    """`observer` measured range and bearing (its body frame) to robot `observed` at t."""

    observer: int
    observed: int
    t: float
    range: float
    bearing: float
    R: np.ndarray


Event = OdometryInput | LandmarkObservation | RobotObservation


@dataclass(frozen=True)
class FilterConfig:
    """What every method of one comparison must share (equal inputs, noise, gate, model).

    - `noise`: input noise densities; the default is the paper's σ_V = σ_ω = 0.1 per 1/6 s sample.
    - `midpoint`: Δθ = ωΔt/2 (True) or Euler (False) in the motion model (estimation.md §1.1).
    - `gate`: Mahalanobis threshold on rᵀS⁻¹r for every update (None disables gating).
    - `input_mode`: "hold" — an input applies from its stamp until the next one (velocity commands,
      MRCLAM); "interval" — an input is the mean over (previous filter time, t] (encoder odometry:
      the step up to t is integrated with the new input).
    - `landmarks`: id → (x, y) of the known static landmarks.
    - `landmark_robots`: robots allowed to use landmarks (None = all; MRCLAM "blind" = {1, 2}).
    """

    noise: ProcessNoise = field(default_factory=lambda: ProcessNoise.per_sample(0.1, 0.1, 1 / 6))
    midpoint: bool = True
    gate: float | None = CHI2_2_99
    input_mode: str = "hold"
    landmarks: Mapping[int, tuple[float, float]] = field(default_factory=dict)
    landmark_robots: frozenset[int] | None = None

    def __post_init__(self) -> None:
        if self.input_mode not in ("hold", "interval"):
            raise ConfigError("input_mode", f"{self.input_mode!r} is not 'hold' or 'interval'")
        if self.gate is not None and not (self.gate > 0 and math.isfinite(self.gate)):
            raise ConfigError("gate", f"{self.gate!r} must be a positive finite χ² value or None")

    def landmark_array(self, landmark: int) -> np.ndarray | None:
        p = self.landmarks.get(landmark)
        return None if p is None else np.asarray(p, dtype=float)
