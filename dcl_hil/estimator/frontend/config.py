"""Front-end tuning: one frozen, validated value object.

Defaults follow `reference/estimation.md` §6: ABD with λ = 10°, the paper's σ_r = 0.02 m, the
calibrated IAV window of §6.3 for σ_r = 2 cm, the known-radius residual test (≤ 2σ_r), the
free-radius test ([R/2, 2R]) and the 0.3 m near-wall rule of the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from dcl_hil.errors import ConfigError


@dataclass(frozen=True, slots=True)
class CylinderClass:
    """A kind of cylinder the front end looks for: robot 2's 12 cm post, or a static landmark."""

    name: str
    radius: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.radius) and 0.005 <= self.radius <= 1.0):
            raise ConfigError(
                f"frontend.cylinders[{self.name}].radius",
                f"{self.radius!r} m is not in [0.005, 1.0]",
            )


ROBOT_CYLINDER = CylinderClass("robot", 0.06)


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"frontend.{name}", f"{value!r} must be a positive finite number")


@dataclass(frozen=True, slots=True)
class FrontEndConfig:
    """Every knob of the scan -> detection pipeline.

    [OPEN] choices, documented here and configurable:
    - `r_extra` is added to the fit covariance (reference §6.4). Default: the paper's experimental
      σ_d = 0.02 m, σ_φ = 2° (§IV-A); calibrate it with NIS on the bench.
    - `range_bias_gain`: the known-radius fit pulls the centre toward the sensor by about
      gain·σ_r²/R (reference §6.3: −0.4 to −0.6 cm at σ_r = 2 cm, R = 6 cm); the range is pushed
      back out by that amount. 0 disables the correction.
    - `occlusion`: "reject" (arc with an occluded end is reported but not fused) or "inflate"
      (fused with its fit covariance multiplied by `occlusion_inflation`).
    - `abd_sigma_r`: the σ_r in ABD's D_max. None means √2·σ_r: the distance between two
      neighbouring points carries both points' range noise, and with plain σ_r = 2 cm a 12 cm
      cylinder at 0.5 m is split by noise in about one scan in ten.
    - `line_ratio_min`: a candidate is a wall piece unless its line-fit RMS exceeds this multiple
      of the known-radius residual RMS (0.8: measured on synthetic 6 cm arcs at σ_r = 2 cm, 1.0
      costs 5–7 % recall at 2–3 m).
    """

    cylinders: tuple[CylinderClass, ...] = (ROBOT_CYLINDER,)
    range_min: float = 0.15
    range_max: float = 12.0
    sigma_r: float = 0.02
    abd_lambda: float = math.radians(10.0)
    abd_sigma_r: float | None = None
    n_min_classify: int = 5
    chord_margin_sigma: float = 3.0
    residual_rms_max_sigma: float = 2.0
    iav_mean_deg: tuple[float, float] = (75.0, 170.0)
    iav_std_max_deg: float = 40.0
    free_radius_ratio: tuple[float, float] = (0.5, 2.0)
    line_ratio_min: float = 0.8
    near_wall_m: float = 0.3
    bump_min_sigma: float = 3.0
    occlusion: str = "reject"
    occlusion_inflation: float = 4.0
    r_extra: tuple[float, float] = (0.02, math.radians(2.0))
    range_bias_gain: float = 0.7
    mount: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))
    gn_iterations: int = 8

    def __post_init__(self) -> None:
        if not self.cylinders:
            raise ConfigError("frontend.cylinders", "needs at least one cylinder class")
        names = [c.name for c in self.cylinders]
        if len(set(names)) != len(names):
            raise ConfigError("frontend.cylinders", f"duplicate class names {names!r}")
        for name in ("range_max", "sigma_r", "abd_lambda", "near_wall_m", "occlusion_inflation"):
            _positive(name, getattr(self, name))
        if not 0.0 <= self.range_min < self.range_max:
            raise ConfigError("frontend.range_min", f"{self.range_min!r} must be in [0, range_max)")
        if self.n_min_classify < 4:
            raise ConfigError(
                "frontend.n_min_classify",
                f"{self.n_min_classify!r}: need >= 4 (IAV needs 2 interior points, a line 3)",
            )
        if self.occlusion not in ("reject", "inflate"):
            raise ConfigError(
                "frontend.occlusion", f"{self.occlusion!r}; allowed: 'reject', 'inflate'"
            )
        lo, hi = self.iav_mean_deg
        if not 0.0 < lo < hi < 180.0:
            raise ConfigError("frontend.iav_mean_deg", f"{self.iav_mean_deg!r} not in (0, 180)")
        lo, hi = self.free_radius_ratio
        if not 0.0 < lo < 1.0 < hi:
            raise ConfigError("frontend.free_radius_ratio", f"{self.free_radius_ratio!r}")
        if min(self.r_extra) < 0.0:
            raise ConfigError("frontend.r_extra", f"{self.r_extra!r} must be >= 0")

    @property
    def abd_sigma(self) -> float:
        return self.abd_sigma_r if self.abd_sigma_r is not None else math.sqrt(2.0) * self.sigma_r

    @property
    def max_radius(self) -> float:
        return max(c.radius for c in self.cylinders)
