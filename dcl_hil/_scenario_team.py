"""A team scenario for N robots, generated from the `team:` section of a scenario file.

The room is a grid of square cells, one robot per cell (row-major, `ceil(√N)` columns). Each cell
has a square pillar at its centre, which the robot patrols around on a circle, and two landmark
cylinders near opposite corners (the diagonal alternates from cell to cell). Pillars hide a
robot's neighbours for part of every lap, so robots keep meeting and losing sight of each other;
a circle keeps `clearance` from the pillar, the landmarks, the cell edge and the neighbouring
cells' circles, so the paths are collision-free by construction (the executed-path check in the
tests confirms the MD49 ramps and wheel errors keep it so).

Every robot carries the template's lidar and target cylinder; every `can_every`-th robot reads its
encoders over CAN. Per trial and robot, drawn from `protocol.seed` and the trial index: the circle's
radius, direction and start phase, and a sequence of segments of random duration and speed with
ω = ±v/r (each segment drives the same circle). Wheel-size errors are drawn once per robot.
The output is plain scenario data: `scenario.parse_scenario` validates it like any file.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from dcl_hil._scenario_fields import Node
from dcl_hil.errors import ConfigError

MIN_ROBOTS, MAX_TEAM = 2, 16


def team_size(value: Any, field: str = "--robots") -> int:
    """`value` as a team size, or a ConfigError naming `field`."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(field, f"{value!r} is not an integer")
    if not MIN_ROBOTS <= value <= MAX_TEAM:
        raise ConfigError(field, f"{value!r} is not within {MIN_ROBOTS}..{MAX_TEAM} robots")
    return value


def _interval(n: Node, key: str, lo: float, hi: float) -> tuple[float, float]:
    value = n.raw(key)
    if not (isinstance(value, list) and len(value) == 2):
        raise ConfigError(n.at(key), f"{value!r} must be [low, high]")
    a, b = (Node({"v": v}, f"{n.at(key)}[{i}]").num("v", lo=lo, hi=hi) for i, v in enumerate(value))
    if b < a:
        raise ConfigError(n.at(key), f"high {b!r} is below low {a!r}")
    return a, b


def expand_team(data: dict, robots: int | None) -> dict:
    """Scenario data with room, landmarks, robots and trials generated for `robots` robots."""
    data = copy.deepcopy(data)
    t = Node(data.pop("team"), "team")
    n = team_size(robots if robots is not None else t.integer("robots"), "--robots")
    t.raw("robots", None)
    cell = t.num("cell", lo=2.0, hi=20.0)
    pillar = t.num("pillar", lo=0.1, hi=cell / 2)
    offset = t.num("landmark_offset", lo=0.0, hi=cell / 2)
    diameter = t.num("landmark_diameter", lo=0.01, hi=1.0)
    radius = _interval(t, "radius", 0.1, cell / 2)
    speed = _interval(t, "speed", 0.01, 0.8)
    segment = _interval(t, "segment", 0.1, 600.0)
    wheel_error = t.num("wheel_error", 0.0, lo=0.0, hi=0.05)
    can_every = t.integer("can_every", 0, lo=0, hi=MAX_TEAM)
    template = t.raw("robot")
    if not isinstance(template, dict):
        raise ConfigError(t.at("robot"), f"expected a mapping, got {template!r}")
    t.done()
    _check_clearance(t, cell, pillar, offset, diameter, radius, template)

    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    centres = [((k % cols + 0.5) * cell, (k // cols + 0.5) * cell) for k in range(n)]
    room = dict(data.pop("room", {}))
    room.update(width=cols * cell, length=rows * cell)
    room["obstacles"] = [
        {"x": x, "y": y, "size_x": pillar, "size_y": pillar, "height": 1.0} for x, y in centres
    ]
    data["room"] = room
    data["landmarks"] = _landmarks(centres, cols, offset, diameter)
    protocol = data.get("protocol", {})
    seed = protocol.get("seed", 0) if isinstance(protocol, dict) else 0
    data["robots"] = _robots(template, n, wheel_error, can_every, seed)
    trials = protocol.get("trials", 1) if isinstance(protocol, dict) else 1
    duration = protocol.get("steps", 1) * protocol.get("step", 1.0)
    data["trials"] = [
        _trial(centres, radius, speed, segment, duration, seed, k) for k in range(int(trials))
    ]
    data["name"] = f"{data.get('name', 'team')}-{n}"
    return data


def _check_clearance(t: Node, cell, pillar, offset, diameter, radius, template) -> None:
    """The circles must stay clear of the pillar, landmarks, cell edge and the next cell."""
    ch = template.get("chassis", {}) if isinstance(template.get("chassis"), dict) else {}
    reach = math.hypot(ch.get("length", 0.36), ch.get("width", 0.24)) / 2 + 0.05
    lo, hi = radius
    if lo - reach <= pillar / math.sqrt(2):
        raise ConfigError(t.at("radius"), f"low {lo!r} lets a robot touch the pillar")
    if hi + reach >= math.hypot(offset, offset) - diameter / 2 or hi + reach >= cell / 2:
        raise ConfigError(t.at("radius"), f"high {hi!r} lets a robot touch a landmark or wall")


def _landmarks(centres, cols: int, offset: float, diameter: float) -> list[dict]:
    out = []
    for k, (x, y) in enumerate(centres):
        flip = 1.0 if (k % cols + k // cols) % 2 == 0 else -1.0
        for s in (1.0, -1.0):
            lx, ly = x + s * offset, y + s * flip * offset
            out.append(
                {"id": len(out) + 1, "x": round(lx, 4), "y": round(ly, 4), "diameter": diameter}
            )
    return out


def _robots(template: dict, n: int, wheel_error: float, can_every: int, seed: int) -> list[dict]:
    rng = np.random.default_rng([seed, 0xC0FFEE])
    out = []
    for i in range(n):
        robot = copy.deepcopy(template)
        robot["name"] = f"robot{i + 1}"
        wheels = dict(robot.get("wheels", {}))
        left, right, track = 1.0 + wheel_error * rng.uniform(-1.0, 1.0, 3)
        wheels.update(left_scale=round(left, 4), right_scale=round(right, 4))
        wheels.update(track_scale=round(track, 4))
        robot["wheels"] = wheels
        if can_every and (i + 1) % can_every == 0:
            robot["encoders"] = {**robot.get("encoders", {}), "transport": "can"}
        out.append(robot)
    return out


def _trial(centres, radius, speed, segment, duration: float, seed: int, k: int) -> dict:
    rng = np.random.default_rng([seed, k])
    initial, motion = {}, {}
    for i, (cx, cy) in enumerate(centres):
        name = f"robot{i + 1}"
        r = rng.uniform(*radius)
        turn = 1.0 if rng.random() < 0.5 else -1.0
        phase = rng.uniform(-math.pi, math.pi)
        heading = math.atan2(
            math.sin(phase + turn * math.pi / 2), math.cos(phase + turn * math.pi / 2)
        )
        initial[name] = [
            round(cx + r * math.cos(phase), 4),
            round(cy + r * math.sin(phase), 4),
            round(heading, 4),
        ]
        segments, total = [], 0.0
        while total < duration:
            dt = round(rng.uniform(*segment), 2)
            v = round(rng.uniform(*speed), 3)
            segments.append([dt, v, round(turn * v / r, 4)])
            total += dt
        motion[name] = segments
    return {"initial": initial, "motion": motion}
