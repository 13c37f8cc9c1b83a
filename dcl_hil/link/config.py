"""Typed configuration of the inter-robot link impairment model, and named presets.

The fields are what a scenario YAML `link:` section holds::

    link:
      preset: wifi-bad          # optional: start from a preset, then override fields
      latency_s: 0.05           # one-way base latency [s]
      jitter_s: 0.02            # std of Gaussian delay added to latency (clipped at 0) [s]
      loss: 0.1                 # independent per-message loss probability
      burst_loss: {p_enter: 0.05, p_exit: 0.3, loss_in_burst: 0.9, step_s: 0.1}
      bandwidth_bps: 1.0e6      # channel rate in bit/s; null = unlimited
      queue_bytes: 65536        # send queue per direction; a message that does not fit is dropped
      overhead_bytes: 0         # per-message header bytes on air (counted for bandwidth only)
      reorder: false            # false: FIFO per direction (a late message holds back later ones)
      outages: [[8.0, 12.0]]    # [start, end) intervals of total loss [s]

Bad values raise `dcl_hil.errors.ConfigError(field, message)` naming the field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from dcl_hil.errors import ConfigError


def _number(value: Any, name: str, *, lo: float = 0.0, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(name, f"expected a number, got {value!r}")
    v = float(value)
    if not (lo <= v <= hi) or math.isnan(v):
        raise ConfigError(name, f"must be in [{lo}, {hi}], got {value!r}")
    return v


def _mapping(value: Any, name: str, allowed: set[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(name, f"expected a mapping, got {value!r}")
    unknown = sorted(set(value) - allowed)
    if unknown:
        raise ConfigError(f"{name}.{unknown[0]}", f"unknown field; allowed: {sorted(allowed)}")
    return value


@dataclass(frozen=True, slots=True)
class BurstLoss:
    """Gilbert–Elliott two-state channel (good/bad), stepped in time every `step_s` seconds.

    [OPEN, chosen] The chain advances with time, not per message: DCL traffic is sparse and
    event-triggered, so a per-message chain would make burst durations depend on the traffic
    rate. Mean burst duration is `step_s / p_exit`, mean good period `step_s / p_enter`. In the bad
    state a message is lost with `loss_in_burst`; in the good state only the independent `loss`
    applies. One chain per unordered robot pair: both directions share the radio channel.
    """

    p_enter: float
    p_exit: float
    loss_in_burst: float = 1.0
    step_s: float | None = 0.1

    def __post_init__(self) -> None:
        _number(self.p_enter, "link.burst_loss.p_enter", hi=1.0)
        _number(self.p_exit, "link.burst_loss.p_exit", hi=1.0)
        _number(self.loss_in_burst, "link.burst_loss.loss_in_burst", hi=1.0)
        if self.step_s is not None and _number(self.step_s, "link.burst_loss.step_s") <= 0:
            raise ConfigError("link.burst_loss.step_s", f"must be > 0, got {self.step_s!r}")
        if self.p_enter + self.p_exit <= 0:
            raise ConfigError("link.burst_loss", "p_enter and p_exit cannot both be 0")

    @property
    def stationary_bad(self) -> float:
        """Long-run fraction of time in the bad state."""
        return self.p_enter / (self.p_enter + self.p_exit)

    @classmethod
    def from_mapping(cls, value: Any, name: str = "link.burst_loss") -> BurstLoss:
        m = _mapping(value, name, {f.name for f in fields(cls)})
        for key in ("p_enter", "p_exit"):
            if key not in m:
                raise ConfigError(f"{name}.{key}", "required")
        return cls(**{k: None if v is None else _number(v, f"{name}.{k}") for k, v in m.items()})


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """One-way impairments applied to every directed robot pair; defaults are a perfect link."""

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    burst_loss: BurstLoss | None = None
    bandwidth_bps: float | None = None
    queue_bytes: int | None = None
    overhead_bytes: int = 0
    reorder: bool = False
    outages: tuple[tuple[float, float], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        _number(self.latency_s, "link.latency_s")
        _number(self.jitter_s, "link.jitter_s")
        _number(self.loss, "link.loss", hi=1.0)
        bw = self.bandwidth_bps
        if bw is not None and _number(bw, "link.bandwidth_bps") <= 0:
            raise ConfigError("link.bandwidth_bps", f"must be > 0 or null, got {bw!r}")
        q = self.queue_bytes
        if q is not None:
            if not isinstance(q, int) or isinstance(q, bool):
                raise ConfigError("link.queue_bytes", f"expected an integer, got {q!r}")
            _number(q, "link.queue_bytes")
        if not isinstance(self.overhead_bytes, int) or self.overhead_bytes < 0:
            raise ConfigError(
                "link.overhead_bytes", f"expected an integer >= 0, got {self.overhead_bytes!r}"
            )
        if not isinstance(self.reorder, bool):
            raise ConfigError("link.reorder", f"expected true or false, got {self.reorder!r}")
        for i, interval in enumerate(self.outages):
            name = f"link.outages[{i}]"
            if len(interval) != 2:
                raise ConfigError(name, f"expected [start, end], got {interval!r}")
            start = _number(interval[0], name, lo=-math.inf)
            end = _number(interval[1], name, lo=-math.inf)
            if end <= start:
                raise ConfigError(name, f"end must be after start, got {list(interval)!r}")

    def in_outage(self, t: float) -> bool:
        return any(start <= t < end for start, end in self.outages)

    @classmethod
    def from_scenario(cls, model: Any) -> LinkConfig:
        """From `dcl_hil.scenario.LinkModel` (duck-typed): bandwidth there is bytes/s with 0 =
        unlimited, and its Gilbert–Elliott chain steps per message (`step_s=None` here)."""
        b = model.burst
        burst = None
        if b.p_good_to_bad > 0:
            burst = BurstLoss(b.p_good_to_bad, b.p_bad_to_good, b.loss_in_bad, step_s=None)
        return cls(
            latency_s=model.latency,
            jitter_s=model.jitter,
            loss=model.loss,
            burst_loss=burst,
            bandwidth_bps=8.0 * model.bandwidth if model.bandwidth > 0 else None,
            outages=tuple(tuple(o) for o in model.outages),
        )

    @classmethod
    def from_mapping(cls, value: Any, name: str = "link") -> LinkConfig:
        """Build from a YAML mapping; `preset: NAME` starts from a preset, other keys override."""
        allowed = {f.name for f in fields(cls)} | {"preset"}
        m = dict(_mapping(value, name, allowed))
        base = preset(m.pop("preset")) if "preset" in m else cls()
        kwargs: dict[str, Any] = {}
        for key, v in m.items():
            if key == "burst_loss":
                kwargs[key] = None if v is None else BurstLoss.from_mapping(v, f"{name}.{key}")
            elif key == "outages":
                if not isinstance(v, list | tuple):
                    raise ConfigError(f"{name}.outages", f"expected [[start, end], ...], got {v!r}")
                for i, iv in enumerate(v):
                    if not isinstance(iv, list | tuple):
                        raise ConfigError(f"{name}.outages[{i}]", f"expected [start, end]: {iv!r}")
                kwargs[key] = tuple(tuple(iv) for iv in v)
            elif key in ("bandwidth_bps", "queue_bytes") and v is None:
                kwargs[key] = None
            elif key in ("queue_bytes", "overhead_bytes", "reorder"):
                kwargs[key] = v
            else:
                kwargs[key] = _number(v, f"{name}.{key}")
        return replace(base, **kwargs)


PRESETS: dict[str, LinkConfig] = {
    "perfect": LinkConfig(),
    # A healthy 802.11n link between two robots a few metres apart.
    "wifi-good": LinkConfig(latency_s=0.005, jitter_s=0.002, loss=0.01, bandwidth_bps=20e6),
    # The paper's "intermittent WiFi" in a concrete basement: delay, loss and ~0.5 s fades.
    "wifi-bad": LinkConfig(
        latency_s=0.05,
        jitter_s=0.03,
        loss=0.1,
        burst_loss=BurstLoss(p_enter=0.05, p_exit=0.2, loss_in_burst=0.9, step_s=0.1),
        bandwidth_bps=1e6,
        queue_bytes=64 * 1024,
    ),
    # Good WiFi with a 4 s blackout in the middle of the paper's 21.6 s run.
    "outage": LinkConfig(
        latency_s=0.005, jitter_s=0.002, loss=0.01, bandwidth_bps=20e6, outages=((8.0, 12.0),)
    ),
}


def preset(name: Any) -> LinkConfig:
    """The named preset; an unknown name raises ConfigError listing the valid ones."""
    if not isinstance(name, str) or name not in PRESETS:
        raise ConfigError("link.preset", f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    return PRESETS[name]


def link_config(value: Any) -> LinkConfig:
    """A LinkConfig from a preset name (`--link wifi-bad`), a YAML mapping, or a LinkConfig."""
    if isinstance(value, LinkConfig):
        return value
    if isinstance(value, str):
        return preset(value)
    if value is None:
        return LinkConfig()
    return LinkConfig.from_mapping(value)
