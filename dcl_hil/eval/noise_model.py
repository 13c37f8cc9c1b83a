"""A fitted measurement- and process-noise model as a versioned YAML file (`dcl_hil.noise/2`).

The file is what `dcl-hil mrclam --fit-noise FILE` writes and `--noise FILE` reads back, so a
sensor is calibrated once and the model applied to any dataset. Writing uses `yaml.safe_dump`,
reading `yaml.safe_load`; every field is checked on load and a bad one raises a `ConfigError`
naming it (`noise.kinds.robot.sigma_b: …`), so the CLI prints one line and exits 2. Unknown keys
are refused too: a typo must not silently fall back to a default.

Per observer (`cameras`) the model holds its camera's bearing error β₀ + k·β (mount yaw and
focal-length scale). Per measurement kind (`landmark`, `robot`) it holds the range bias
b(ρ, β) = b₀ + ρ·(b₁ + c₂·β²) (a range from apparent size, shrunk towards the image edges) and
the bearing bias (all subtracted from the measurement), σ_r(ρ) = a + c·ρ, σ_b(ρ) = √(σ_b₀² +
(d/ρ)²), the range–bearing correlation, the lag-1 correlation of successive residuals of one
(observer, target) pair and the variance inflation applied for their correlation in time. What
`R(ρ)` returns is the inflated covariance the filter is given; the raw σ stay in the file so the
inflation is visible. The odometry part holds the input noise densities, their growth with |V|
and |ω| and the commands' lag; `camera_latency_s` is how much older an image is than its stamp.
"""

from __future__ import annotations

import itertools
import math
import pathlib
from dataclasses import asdict, dataclass, field, fields

import numpy as np
import yaml

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.models import ProcessNoise

SCHEMA = "dcl_hil.noise/2"
SCHEMA_1 = "dcl_hil.noise/1"  # still read: no camera terms, no bearing-dependent range scale
KINDS = ("landmark", "robot")


@dataclass(frozen=True)
class KindNoise:
    """The range–bearing noise of one measurement kind (module doc); σ in m and rad."""

    range_bias: float
    range_bias_per_m: float
    range_bias_per_m_rad2: float  # c₂: the range scale error grows with bearing² (schema /2)
    bearing_bias: float
    sigma_r: float
    sigma_r_per_m: float
    sigma_b: float
    sigma_b_offset_m: float
    corr_rb: float
    rho_range: float
    rho_bearing: float
    inflation_range: float
    inflation_bearing: float
    count: int
    outliers: int
    # schema /2: the correlation of one pair's normalized residuals against the time between
    # them (measured at lags `corr_lags_s`), and the filter memory they count over. With them
    # each measurement gets its own inflation (`neighbour_inflation`) instead of the constant one.
    corr_lags_s: tuple[float, ...] = ()
    corr_range: tuple[float, ...] = ()
    corr_bearing: tuple[float, ...] = ()
    memory_s: float = 0.0

    def bias(self, rho, bearing=0.0):
        """(range, bearing) bias expected at measured range ρ and bearing β (floats or arrays),
        to subtract from the measurement."""
        scale = self.range_bias_per_m + self.range_bias_per_m_rad2 * np.square(bearing)
        return self.range_bias + scale * rho, self.bearing_bias

    def raw_sigmas(self, rho: float) -> tuple[float, float]:
        """(σ_r, σ_b) of one measurement at range ρ, before the inflation."""
        s_r = self.sigma_r + self.sigma_r_per_m * rho
        s_b = math.hypot(self.sigma_b, self.sigma_b_offset_m / max(rho, 0.1))
        return s_r, s_b

    def R(self, rho: float, inflation: tuple[float, float] | None = None) -> np.ndarray:
        """The inflated 2×2 covariance over (range, bearing) the filter is given at range ρ;
        `inflation` = (k_r, k_b) of this measurement, or None for the constant factors."""
        k_r, k_b = inflation or (self.inflation_range, self.inflation_bearing)
        s_r, s_b = self.raw_sigmas(rho)
        s_r *= math.sqrt(k_r)
        s_b *= math.sqrt(k_b)
        c = self.corr_rb * s_r * s_b
        return np.array([[s_r**2, c], [c, s_b**2]])

    def neighbour_inflation(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(k_r, k_b) per measurement of one (observer, target) pair at sorted stamps `t`:
        k_i = 1 + Σ_{j≠i, |t_j − t_i| < memory} ρ̂(|t_j − t_i|), ρ̂ the measured correlation
        (linear between the lags, its first value below them, 0 beyond the last), at least 1.
        Σ_j ρ̂_ij is measurement i's share of the variance of the pair's summed errors within
        the filter's memory: a target seen once gets its raw R, one seen 40 times in the memory
        an R that counts them as the few independent measurements they are."""
        out = []
        for corr in (self.corr_range, self.corr_bearing):
            k = np.ones(len(t))
            for lag in range(1, len(t)):  # t sorted: the lag-th neighbour is ever further away
                d = t[lag:] - t[:-lag]
                near = d < self.memory_s
                if not near.any():
                    break
                c = np.where(near, np.interp(d, self.corr_lags_s, corr, right=0.0), 0.0)
                k[lag:] += c
                k[:-lag] += c
            out.append(np.maximum(k, 1.0))
        return out[0], out[1]


@dataclass(frozen=True)
class CameraNoise:
    """One observer's camera: bearing error β₀ + k·β (mount yaw, focal-length scale) [rad]."""

    bearing_bias: float
    bearing_scale: float

    def bias(self, bearing):
        return self.bearing_bias + self.bearing_scale * bearing


@dataclass(frozen=True)
class OdometryNoise:
    """Input noise densities fitted against ground truth (ProcessNoise's σ_v, σ_ω, heading RW)."""

    sigma_v: float
    sigma_w: float
    sigma_theta_rw: float
    horizon_s: float
    command_lag_s: float  # commands take effect this much after their stamp (moved in the filter)
    var_v_per_m: float  # forward variance [m²] per metre driven (ProcessNoise.q_v_per_v)
    var_v_per_rad: float  # forward variance [m²] per radian turned (q_v_per_w)
    var_w_per_m: float  # heading variance [rad²] per metre driven (q_w_per_v)
    var_w_per_rad: float  # heading variance [rad²] per radian turned (q_w_per_w)

    def process_noise(self) -> ProcessNoise:
        """The filters' ProcessNoise: densities growing with |V| and |ω|."""
        return ProcessNoise(
            self.sigma_v**2, self.sigma_w**2, self.sigma_theta_rw**2,
            self.var_v_per_m, self.var_v_per_rad, self.var_w_per_m, self.var_w_per_rad,
        )  # fmt: skip


@dataclass(frozen=True)
class NoiseModel:
    """Per-kind measurement noise, optional odometry noise, and where it was fitted."""

    kinds: dict[str, KindNoise]
    odometry: OdometryNoise | None
    provenance: dict
    camera_latency_s: float = 0.0  # images are taken this much before their stamp
    cameras: dict[int, CameraNoise] = field(default_factory=dict)  # per observer (schema /2)

    def correct(self, observer: int, is_robot: np.ndarray, rng: np.ndarray, bearing: np.ndarray):
        """(range, bearing) of `observer`'s measurements with the biases removed: its camera's
        bearing error first, then each kind's range and bearing bias (at the corrected bearing,
        as they were fitted)."""
        if observer in self.cameras:
            bearing = bearing - self.cameras[observer].bias(bearing)
        out_r, out_b = np.array(rng, dtype=float), np.array(bearing, dtype=float)
        for kind, sel in (("robot", is_robot), ("landmark", ~is_robot)):
            d_r, d_b = self.kinds[kind].bias(out_r[sel], out_b[sel])
            out_r[sel] -= d_r
            out_b[sel] -= d_b
        return out_r, out_b

    @property
    def command_lag_s(self) -> float:
        return 0.0 if self.odometry is None else self.odometry.command_lag_s

    def as_dict(self) -> dict:
        return {
            "schema": SCHEMA,
            "camera_latency_s": self.camera_latency_s,
            "cameras": {n: asdict(c) for n, c in sorted(self.cameras.items())},
            "kinds": {k: asdict(v) for k, v in self.kinds.items()},
            "odometry": None if self.odometry is None else asdict(self.odometry),
            "provenance": self.provenance,
        }


# Fields that must be ≥ 0 (σ, counts, inflation ≥ 1 is checked separately); correlations in (−1, 1).
_NONNEGATIVE = {"sigma_r", "sigma_r_per_m", "sigma_b", "sigma_b_offset_m", "count", "outliers"}
_NONNEGATIVE |= {
    "sigma_v",
    "sigma_w",
    "sigma_theta_rw",
    "horizon_s",
    "var_v_per_m",
    "var_v_per_rad",
}
_NONNEGATIVE |= {"var_w_per_m", "var_w_per_rad"}
_CORRELATIONS = {"corr_rb", "rho_range", "rho_bearing"}
_NONNEGATIVE |= {"memory_s"}
V1_CORRELATION = {"corr_lags_s": [], "corr_range": [], "corr_bearing": [], "memory_s": 0.0}
_INFLATIONS = {"inflation_range", "inflation_bearing"}


def dump(model: NoiseModel, path: str | pathlib.Path) -> None:
    """Write `model` as YAML (safe_dump, plain floats)."""
    text = yaml.safe_dump(_plain(model.as_dict()), sort_keys=False, default_flow_style=False)
    pathlib.Path(path).write_text(text)


def load(path: str | pathlib.Path) -> NoiseModel:
    """Read and check a model file; any problem is a ConfigError naming the field."""
    path = pathlib.Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError("--noise", f"cannot read {str(path)!r} ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError("--noise", f"{str(path)!r} is not valid YAML{where}") from None
    return from_dict(doc)


def from_dict(doc) -> NoiseModel:
    """The model in `doc` (a parsed file), every field checked."""
    _mapping(doc, "noise")
    schema = doc.get("schema")
    if schema not in (SCHEMA, SCHEMA_1):
        raise ConfigError(
            "noise.schema", f"{schema!r}; this version reads {SCHEMA!r}, {SCHEMA_1!r}"
        )
    v1 = schema == SCHEMA_1
    required = {"schema", "camera_latency_s", "kinds", "odometry", "provenance"}
    _keys(doc, "noise", required=required if v1 else required | {"cameras"})
    latency = doc["camera_latency_s"]
    if type(latency) not in (int, float) or not math.isfinite(latency):
        raise ConfigError("noise.camera_latency_s", f"{latency!r} is not a finite number")
    kinds_doc = _mapping(doc["kinds"], "noise.kinds")
    unknown = sorted(set(kinds_doc) - set(KINDS), key=str)
    if unknown:
        raise ConfigError(f"noise.kinds.{unknown[0]}", f"unknown kind; choose from {list(KINDS)}")
    missing = [k for k in KINDS if k not in kinds_doc]
    if missing:
        raise ConfigError(f"noise.kinds.{missing[0]}", "missing")
    v1_defaults = {"range_bias_per_m_rad2": 0.0, **V1_CORRELATION} if v1 else {}
    kinds = {k: _record(KindNoise, kinds_doc[k], f"noise.kinds.{k}", v1_defaults) for k in KINDS}
    cameras = {} if v1 else _cameras(doc["cameras"])
    odometry = None
    if doc["odometry"] is not None:
        odometry = _record(OdometryNoise, doc["odometry"], "noise.odometry")
    provenance = _mapping(doc["provenance"], "noise.provenance")
    return NoiseModel(kinds, odometry, dict(provenance), float(latency), cameras)


def _cameras(doc) -> dict[int, CameraNoise]:
    """The per-observer camera records; keys are robot ids (YAML writes them as strings)."""
    out = {}
    for key, value in _mapping(doc, "noise.cameras").items():
        try:
            robot = int(key)
        except ValueError:
            raise ConfigError(f"noise.cameras.{key}", "not a robot id") from None
        out[robot] = _record(CameraNoise, value, f"noise.cameras.{key}")
    return out


def _record(cls, doc, where: str, defaults: dict | None = None):
    """An instance of dataclass `cls` from mapping `doc`, every value finite and in range;
    `defaults`: the fields an older schema does not have, and their values."""
    doc = {**(defaults or {}), **_mapping(doc, where)}
    names = [f.name for f in fields(cls)]
    _keys(doc, where, required=set(names))
    values = {}
    for f in fields(cls):
        value, name = doc[f.name], f"{where}.{f.name}"
        if f.type.startswith("tuple"):
            values[f.name] = _series(value, name, doc)
            continue
        if f.type == "int":
            if type(value) is not int:
                raise ConfigError(name, f"{value!r} is not an integer")
        elif type(value) not in (int, float) or not math.isfinite(value):
            raise ConfigError(name, f"{value!r} is not a finite number")
        if f.name in _NONNEGATIVE and value < 0:
            raise ConfigError(name, f"{value!r} is negative")
        if f.name in _CORRELATIONS and not -1 < value < 1:
            raise ConfigError(name, f"{value!r} is not a correlation in (-1, 1)")
        if f.name in _INFLATIONS and value < 1:
            raise ConfigError(name, f"{value!r}: a variance inflation is at least 1")
        values[f.name] = float(value) if f.type == "float" else value
    return cls(**values)


def _series(value, name: str, doc: dict) -> tuple[float, ...]:
    """A correlation function's lags (≥ 0, increasing) or values (in (−1, 1), one per lag)."""
    if not isinstance(value, list) or any(
        type(v) not in (int, float) or not math.isfinite(v) for v in value
    ):
        raise ConfigError(name, f"{value!r} is not a list of finite numbers")
    if name.endswith("corr_lags_s"):
        if any(v < 0 for v in value) or any(b <= a for a, b in itertools.pairwise(value)):
            raise ConfigError(name, f"{value!r}: lags must be ≥ 0 and increasing")
    else:
        if len(value) != len(doc.get("corr_lags_s", ())):
            raise ConfigError(name, f"{len(value)} values for {len(doc['corr_lags_s'])} lags")
        if not all(-1 < v < 1 for v in value):
            raise ConfigError(name, f"{value!r}: a correlation is in (-1, 1)")
    return tuple(float(v) for v in value)


def _mapping(doc, where: str) -> dict:
    if not isinstance(doc, dict):
        raise ConfigError(where, f"expected a mapping, got {type(doc).__name__}")
    return doc


def _keys(doc: dict, where: str, required: set[str]) -> None:
    extra = sorted(set(doc) - required, key=str)
    if extra:
        raise ConfigError(f"{where}.{extra[0]}", "unknown field")
    missing = sorted(required - set(doc))
    if missing:
        raise ConfigError(f"{where}.{missing[0]}", "missing")


def _plain(value):
    """numpy scalars and tuples → plain Python, so safe_dump writes plain YAML."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
