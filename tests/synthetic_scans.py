"""Analytic lidar scans of a polygonal room with cylinders: a fixture of the front-end tests, the
golden outputs and the front-end benchmark.

Ray casting is exact (ray–segment and ray–circle intersections, vectorized over beams). Noise
model: Gaussian range noise σ_r per beam, optional per-beam angle jitter, optional common
per-scan angle offset (the paper's σ_φ = 2° read as a bearing error of the whole measurement),
and the RPLIDAR's angular step with a random phase. Beams are emitted in the device's clockwise
measurement order, stamped across the revolution, as a `Scan` in REP 103 angles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dcl_hil.samples import Scan


@dataclass(frozen=True, slots=True)
class Floorplan:
    """A 2-D map to cast rays in: walls as segments (k, 4) = x0, y0, x1, y1 and cylinders (m, 3) =
    cx, cy, radius (the PyBullet `emulator.world.World` is the bench's 3-D one)."""

    walls: np.ndarray
    cylinders: np.ndarray

    @staticmethod
    def room(width: float, height: float, cylinders=()) -> Floorplan:
        """Axis-aligned room [0, width] × [0, height]."""
        c = [
            (0, 0, width, 0),
            (width, 0, width, height),
            (width, height, 0, height),
            (0, height, 0, 0),
        ]
        cyl = np.asarray(cylinders, dtype=float).reshape(-1, 3)
        return Floorplan(np.asarray(c, dtype=float), cyl)


def cast(plan: Floorplan, origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance along unit `directions` (n, 2) from `origin` to the first surface (inf if none)."""
    ox, oy = origin
    dx, dy = directions[:, 0:1], directions[:, 1:2]
    best = np.full(len(directions), np.inf)
    if len(plan.walls):
        x0, y0, x1, y1 = (plan.walls[:, i][None, :] for i in range(4))
        ex, ey = x1 - x0, y1 - y0
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((x0 - ox) * ey - (y0 - oy) * ex) / den
            u = ((x0 - ox) * dy - (y0 - oy) * dx) / den
        hit = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
        best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
    if len(plan.cylinders):
        cx, cy, r = (plan.cylinders[:, i][None, :] for i in range(3))
        fx, fy = ox - cx, oy - cy
        b = dx * fx + dy * fy
        disc = b * b - (fx * fx + fy * fy - r * r)
        with np.errstate(invalid="ignore"):
            t = -b - np.sqrt(disc)
        hit = (disc >= 0.0) & (t > 1e-9)
        best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
    return best


def synthetic_scan(
    plan: Floorplan,
    pose: tuple[float, float, float],
    rng: np.random.Generator,
    *,
    step: float = np.radians(360.0 / 787),
    sigma_r: float = 0.02,
    beam_angle_sigma: float = 0.0,
    scan_angle_sigma: float = 0.0,
    range_max: float = 12.0,
    t0: float = 0.0,
    period: float = 0.1,
) -> Scan:
    """One revolution seen from the sensor `pose` (x, y, yaw in the world), as a `Scan`."""
    n = round(2.0 * np.pi / step)
    phase = rng.uniform(0.0, step)
    reported = np.pi - phase - step * np.arange(n)  # clockwise, like the device
    offset = rng.normal(0.0, scan_angle_sigma) if scan_angle_sigma > 0.0 else 0.0
    true = reported + offset + (rng.normal(0.0, beam_angle_sigma, n) if beam_angle_sigma else 0.0)
    x, y, yaw = pose
    d = np.stack([np.cos(true + yaw), np.sin(true + yaw)], -1)
    r = cast(plan, np.array([x, y]), d) + rng.normal(0.0, sigma_r, n)
    r = np.where(np.isfinite(r) & (r > 0.0) & (r <= range_max), r, 0.0)
    t = t0 + period * np.arange(n) / n
    reported = (reported + np.pi) % (2.0 * np.pi) - np.pi
    return Scan(stamp=float(t[-1]), angle=reported, range=r, quality=np.full(n, 47), t=t)
