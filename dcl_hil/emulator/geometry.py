"""The static room as one triangle mesh: walls, box obstacles and landmark posts.

Bullet casts rays against a concave triangle mesh (BVH, exact ray–triangle tests) 3–4× faster than
against primitives, and cylinders are the most expensive primitive (pybullet-notes §4–5). Posts are
N-gon prisms with vertex radius 2r/(1 + cos(π/N)), which splits the polygon error evenly: a ray
reads within ±r(1 − cos(π/N))/(1 + cos(π/N)) of the true circle (±0.24 % of r at N = 32).
The robots' targets are cast the same way: as `Mesh.post` prisms in the ray-only client (`rays`),
moved to their robots' poses; the physics client keeps them as `GEOM_CYLINDER` links.
"""

from __future__ import annotations

import math

import numpy as np

from dcl_hil.scenario import Room, Scenario

POST_SIDES = 32

# Outward-facing triangles of a unit cube whose corners are indexed by bits (x, y, z).
_BOX_FACES = np.array(
    [
        [0, 2, 6], [0, 6, 4],  # y = 0 ... (two per face; orientation irrelevant for rays)
        [1, 5, 7], [1, 7, 3],
        [0, 4, 5], [0, 5, 1],
        [2, 3, 7], [2, 7, 6],
        [0, 1, 3], [0, 3, 2],
        [4, 6, 7], [4, 7, 5],
    ]
)  # fmt: skip


class Mesh:
    """Vertices and triangle indices accumulated from simple solids."""

    def __init__(self) -> None:
        self.vertices: list[np.ndarray] = []
        self.triangles: list[np.ndarray] = []
        self._count = 0

    def _add(self, vertices: np.ndarray, triangles: np.ndarray) -> None:
        self.vertices.append(vertices)
        self.triangles.append(triangles + self._count)
        self._count += len(vertices)

    def box(
        self, cx: float, cy: float, sx: float, sy: float, yaw: float, z0: float, z1: float
    ) -> None:
        """A box with footprint sx × sy centred at (cx, cy), rotated by yaw, from z0 to z1."""
        bits = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float)
        local = (bits[:, :2] - 0.5) * (sx, sy)
        c, s = math.cos(yaw), math.sin(yaw)
        xy = local @ np.array([[c, s], [-s, c]]) + (cx, cy)
        z = np.where(bits[:, 2] > 0, z1, z0)
        self._add(np.column_stack([xy, z]), _BOX_FACES)

    def post(self, cx: float, cy: float, radius: float, z0: float, z1: float) -> None:
        """A vertical cylinder as a POST_SIDES-gon prism with the balanced vertex radius."""
        n = POST_SIDES
        rv = 2.0 * radius / (1.0 + math.cos(math.pi / n))
        a = np.arange(n) * (2.0 * math.pi / n)
        ring = np.column_stack([cx + rv * np.cos(a), cy + rv * np.sin(a)])
        verts = np.vstack(
            [np.column_stack([ring, np.full(n, z0)]), np.column_stack([ring, np.full(n, z1)])]
        )
        i = np.arange(n)
        j = (i + 1) % n
        sides = np.vstack([np.column_stack([i, j, j + n]), np.column_stack([i, j + n, i + n])])
        fan = np.arange(1, n - 1)
        caps = np.vstack(
            [
                np.column_stack([np.zeros(n - 2, int), fan + 1, fan]),
                np.column_stack([np.full(n - 2, n), fan + n, fan + n + 1]),
            ]
        )
        self._add(verts, np.vstack([sides, caps]))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (n, 3) float, flat int indices) as createCollisionShape wants them."""
        return np.vstack(self.vertices), np.concatenate(self.triangles).ravel().astype(int)


def walls(mesh: Mesh, room: Room) -> None:
    """Four walls whose inner faces are x = 0, x = width, y = 0, y = length."""
    t, w, ln, h = room.wall_thickness, room.width, room.length, room.wall_height
    mesh.box(-t / 2, ln / 2, t, ln + 2 * t, 0.0, 0.0, h)
    mesh.box(w + t / 2, ln / 2, t, ln + 2 * t, 0.0, 0.0, h)
    mesh.box(w / 2, -t / 2, w, t, 0.0, 0.0, h)
    mesh.box(w / 2, ln + t / 2, w, t, 0.0, 0.0, h)


def static_mesh(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The whole static scene (walls, obstacles, landmark posts) as one mesh."""
    mesh = Mesh()
    walls(mesh, scenario.room)
    for b in scenario.room.obstacles:
        mesh.box(b.x, b.y, b.size_x, b.size_y, b.yaw, 0.0, b.height)
    for lm in scenario.landmarks:
        mesh.post(lm.x, lm.y, lm.diameter / 2, 0.0, lm.height)
    return mesh.arrays()
