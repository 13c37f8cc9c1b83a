"""Start poses that leave every robot clear of walls, obstacles, landmarks and the other robots.

A robot placed overlapping something is not refused by the physics: it is pushed out on the
first step, so the trial starts somewhere else than the file says and the estimators are
initialized at the wrong pose. Each robot's footprint is the rectangle around base_link that
holds its chassis, wheels and carried cylinder; it must keep `MARGIN` from everything else.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from dcl_hil.errors import ConfigError

if TYPE_CHECKING:
    from dcl_hil.scenario import Landmark, Pose2D, Robot, Room

MARGIN = 0.01  # m of clearance a start pose keeps from any other body


def half_extents(robot: Robot) -> tuple[float, float]:
    """Half length (x) and half width (y) of the robot's footprint on base_link."""
    ch, w, tg = robot.chassis, robot.wheels, robot.target
    hx = max(ch.length / 2, w.true_radius("left"), w.true_radius("right"))
    hy = max(ch.width / 2, w.true_track / 2 + w.width / 2)
    if tg is not None:
        hx = max(hx, abs(tg.x) + tg.diameter / 2)
        hy = max(hy, abs(tg.y) + tg.diameter / 2)
    return hx, hy


def _corners(x: float, y: float, yaw: float, hx: float, hy: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


def _rects_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex quadrilaterals given by their corners."""
    if (a.max(axis=0) <= b.min(axis=0)).any() or (b.max(axis=0) <= a.min(axis=0)).any():
        return False  # apart along x or y (the common case, cheap: teams check many pairs)
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for nx, ny in np.column_stack([-edges[:, 1], edges[:, 0]]):
            pa, pb = a @ (nx, ny), b @ (nx, ny)
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def _circle_overlaps(pose: Pose2D, hx: float, hy: float, cx: float, cy: float, r: float) -> bool:
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    dx, dy = cx - pose.x, cy - pose.y
    u, v = c * dx + s * dy, -s * dx + c * dy  # circle centre in the robot frame
    return math.hypot(max(abs(u) - hx, 0.0), max(abs(v) - hy, 0.0)) < r


def check_start_poses(
    field: str,
    initial: Mapping[str, Pose2D],
    robots: Sequence[Robot],
    room: Room,
    landmarks: Sequence[Landmark],
) -> None:
    """Raise `ConfigError(field.<robot>)` for the first start pose that overlaps anything."""
    placed: list[tuple[str, np.ndarray]] = []
    for robot in robots:
        pose, at = initial[robot.name], f"{field}.{robot.name}"
        hx, hy = (h + MARGIN for h in half_extents(robot))
        mine = _corners(pose.x, pose.y, pose.theta, hx, hy)
        where = f"({pose.x:g}, {pose.y:g}, {pose.theta:g}) puts {robot.name}'s footprint"
        size = f"{2 * hx - 2 * MARGIN:.3g} × {2 * hy - 2 * MARGIN:.3g} m"
        lo, hi = mine.min(axis=0), mine.max(axis=0)
        if lo[0] <= 0 or lo[1] <= 0 or hi[0] >= room.width or hi[1] >= room.length:
            raise ConfigError(at, f"{where} ({size}) into a wall (keep {MARGIN:g} m clear)")
        for i, b in enumerate(room.obstacles):
            box = _corners(b.x, b.y, b.yaw, b.size_x / 2, b.size_y / 2)
            if _rects_overlap(mine, box):
                raise ConfigError(
                    at, f"{where} ({size}) into room.obstacles[{i}] at ({b.x:g}, {b.y:g})"
                )
        for lm in landmarks:
            if _circle_overlaps(pose, hx, hy, lm.x, lm.y, lm.diameter / 2):
                raise ConfigError(
                    at, f"{where} ({size}) onto landmark {lm.id} at ({lm.x:g}, {lm.y:g})"
                )
        for other, theirs in placed:
            if _rects_overlap(mine, theirs):
                raise ConfigError(at, f"{where} ({size}) onto {other}'s start pose")
        placed.append((robot.name, _corners(pose.x, pose.y, pose.theta, hx - MARGIN, hy - MARGIN)))
