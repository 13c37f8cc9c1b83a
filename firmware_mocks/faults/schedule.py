"""A fault schedule: a YAML list of entries, validated like a scenario.

    - {at: 5.0, duration: 2.0, device: lidar, kind: stall}
    - {at: 10.0, device: lidar, kind: health, status: error, code: 3}
    - {at: 0.0, device: lidar, kind: corrupt, rate: 0.02}
    - {at: 4.0, duration: 1.0, device: md49, robot: robot2, kind: no_reply}

`at` is seconds from the start (the moment the ports file is written, when served); `duration`
omitted means until the end (instant kinds take none). `robot` names the robot in `dcl-hil
emulate` and is refused where there is only one device. A mistake is a `ConfigError` naming the
entry and key (`faults.yaml[2].rate: 1.5 must be <= 1`), which the CLI prints as one line, exit 2.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from dcl_hil._scenario_fields import Node, number, short, show
from dcl_hil._scenario_yaml import read_yaml
from dcl_hil.errors import ConfigError
from firmware_mocks.faults.kinds import DEVICES, KINDS, Param

MAX_ENTRIES = 10_000


@dataclass(frozen=True, slots=True)
class Fault:
    """One scheduled fault; `params` holds every parameter of its kind (defaults filled in)."""

    kind: str
    device: str
    at: float
    duration: float | None = None
    robot: str | None = None
    params: Mapping[str, float | int | str] = field(default_factory=dict)

    @property
    def end(self) -> float:
        """When it ends: `at` for an instant kind, inf when it lasts until the end."""
        if KINDS[self.kind].instant:
            return self.at
        return math.inf if self.duration is None else self.at + self.duration

    def log_fields(self) -> dict[str, Any]:
        """What a fault-log line says of it besides time and phase."""
        return {"device": self.device, "robot": self.robot, "kind": self.kind, **self.params}


def make_fault(
    kind: Any,
    device: Any,
    at: Any,
    duration: Any = None,
    robot: Any = None,
    params: Mapping[str, Any] | None = None,
    *,
    where: str = "fault",
    robots: Sequence[str] | None = None,
) -> Fault:
    """A checked `Fault`; `robots` lists the robots an entry may name (None: it may name none)."""
    if not isinstance(device, str) or device not in DEVICES:
        raise ConfigError(f"{where}.device", f"{short(device)} is not one of {', '.join(DEVICES)}")
    spec = KINDS.get(kind) if isinstance(kind, str) else None
    if spec is None or device not in spec.devices:
        have = ", ".join(k for k, s in KINDS.items() if device in s.devices)
        raise ConfigError(
            f"{where}.kind", f"{short(kind)} is not a {device} fault; {device} has: {have}"
        )
    at_s = number(at, f"{where}.at", lo=0.0)
    if duration is not None:
        if spec.instant:
            raise ConfigError(f"{where}.duration", f"{kind!r} is instant and takes no duration")
        duration = number(duration, f"{where}.duration", lo=0.0, lo_open=True)
    if robots is None and robot is not None:
        raise ConfigError(f"{where}.robot", "only `dcl-hil emulate` serves several robots")
    if robots is not None and robot is None:
        raise ConfigError(f"{where}.robot", f"is required here: one of {', '.join(robots)}")
    if robots is not None and robot not in robots:
        raise ConfigError(f"{where}.robot", f"{short(robot)} is not one of {', '.join(robots)}")
    given = dict(params or {})
    unknown = sorted(set(map(str, given)) - set(spec.params))
    if unknown:
        allowed = ", ".join(spec.params) or "none"
        raise ConfigError(
            f"{where}.{unknown[0]}", f"not a parameter of {kind!r}; it takes: {allowed}"
        )
    values = {
        name: _param(given.get(name, p.default), p, f"{where}.{name}")
        for name, p in spec.params.items()
    }
    return Fault(kind, device, at_s, duration, robot, values)


def _param(value: Any, p: Param, where: str) -> float | int | str:
    if p.choices:
        if value not in p.choices:
            raise ConfigError(where, f"{short(value)} is not one of {', '.join(p.choices)}")
        return value
    if p.integer and (isinstance(value, bool) or not isinstance(value, int)):
        raise ConfigError(where, f"{show(value)} is not an integer")
    x = number(value, where, lo=p.lo, hi=p.hi)
    return int(value) if p.integer else x


def parse_schedule(
    data: Any, source: str = "faults", *, robots: Sequence[str] | None = None
) -> tuple[Fault, ...]:
    """The faults of a schedule's plain data (a list of mappings), in the order given."""
    if data is None:
        return ()
    if not isinstance(data, list):
        raise ConfigError(source, f"expected a list of faults, got {show(data)}")
    if len(data) > MAX_ENTRIES:
        raise ConfigError(source, f"has {len(data)} entries; at most {MAX_ENTRIES} allowed")
    faults = []
    for i, entry in enumerate(data):
        where = f"{source}[{i}]"
        node = Node(entry, where)
        fixed = {k: node.raw(k, None) for k in ("at", "duration", "device", "robot")}
        kind = node.raw("kind")
        if fixed["at"] is None:
            raise ConfigError(f"{where}.at", "is required (seconds from the start)")
        params = {k: v for k, v in entry.items() if k not in fixed and k != "kind"}
        faults.append(make_fault(kind, where=where, robots=robots, params=params, **fixed))
    return tuple(faults)


def load_schedule(
    path: str | pathlib.Path, *, robots: Sequence[str] | None = None
) -> tuple[Fault, ...]:
    """Read and check a schedule file (safe YAML, bounded, every key once)."""
    path = pathlib.Path(path)
    return parse_schedule(read_yaml(path, what="--faults"), path.name, robots=robots)
