"""What a lidar ray meets: a ray-only client holding the static mesh and mesh copies of targets.

Why not `rayTestBatch` in the physics client: Bullet runs its iterative convex cast against every
convex shape whose box a ray crosses and applies `collisionFilterMask` only afterwards, so
excluding a lidar's own robot saved nothing, and every team lidar starts its rays 2 cm from its own
target cylinder, inside that cylinder's box: 25–35 µs a ray in a team against 5 µs for the static
mesh alone. Against triangle meshes Bullet casts exactly through a BVH, cheaply.

The ray client holds:
- the static scene (walls, obstacles, posts: `geometry.static_mesh`), the physics client's very
  triangles, so the same hits;
- one copy of each robot's target as a `geometry.POST_SIDES`-gon prism with the balanced vertex
  radius (like the posts: a ray reads within ±0.24 % of the radius of the true circle, ±0.14 mm
  for a 12 cm target, where Bullet's convex cast of the `GEOM_CYLINDER` read up to 7 mm short
  and caught rays up to 1.3 mm outside its silhouette), put in its robot's collision group and
  moved to the target's physics pose (`place`) before the rays of a new step;
- nothing else: no floor and no chassis, wheels or casters, which `World.cast` keeps out of reach
  (a call whose rays could touch them is cast in the physics client instead).
A lidar casts with its own robot's group masked out, so its own target (the only part of it
there) never appears in its scan; that copy's BVH costs a ray little. Intersecting the targets
in numpy instead (exact circles) was measured too: as exact, but its ≈ 40 array calls per lidar
service cost more than Bullet's BVH test of ten prisms.
"""

from __future__ import annotations

from operator import itemgetter

import numpy as np

from dcl_hil.emulator.bullet import pybullet as p
from dcl_hil.emulator.geometry import Mesh
from dcl_hil.scenario import CylinderTarget

MAX_RAYS = 16383  # rayTestBatch returns nothing at 16384 and raises above (pybullet-notes §3)


def batch_fractions(client: int, origins: np.ndarray, ends: np.ndarray, mask: int) -> np.ndarray:
    """Bullet's hit fraction along each ray in `client` (1.0 for a miss), in capped batches.

    A miss comes back as (-1, -1, 1.0, …): Bullet's fraction of a miss is 1.0, so the fractions
    are taken as they are (`tests/test_emulator_rays.py` checks it)."""
    n = len(origins)
    if n <= MAX_RAYS:  # the usual call: one batch
        hits = p.rayTestBatch(
            origins, ends, numThreads=1, collisionFilterMask=mask, physicsClientId=client
        )
        return np.fromiter(map(_FRACTION, hits), float, n)
    return np.concatenate(
        [
            batch_fractions(client, origins[a : a + MAX_RAYS], ends[a : a + MAX_RAYS], mask)
            for a in range(0, n, MAX_RAYS)
        ]
    )


_FRACTION = itemgetter(2)  # (object id, link index, hit fraction, hit position, hit normal)


class RayScene:
    """The static mesh and the targets' copies in a DIRECT client of their own (never stepped)."""

    def __init__(
        self,
        vertices: np.ndarray,
        indices: np.ndarray,
        targets: list[tuple[CylinderTarget, int]],
        mask: int,
    ) -> None:
        """`targets`: each target with its robot's collision group; `mask` every group's bit."""
        self.client = p.connect(p.DIRECT)
        c = dict(physicsClientId=self.client)
        shape = p.createCollisionShape(
            p.GEOM_MESH, vertices=vertices.tolist(), indices=indices.tolist(), **c
        )
        p.createMultiBody(0, shape, **c)
        self.targets = []
        for target, group in targets:
            prism = Mesh()
            prism.post(0.0, 0.0, target.diameter / 2, -target.height / 2, target.height / 2)
            v, i = prism.arrays()
            shape = p.createCollisionShape(
                p.GEOM_MESH, vertices=v.tolist(), indices=i.tolist(), **c
            )
            body = p.createMultiBody(0, shape, **c)
            p.setCollisionFilterGroupMask(body, -1, group, mask, **c)
            self.targets.append(body)

    def place(self, poses: list[tuple[tuple[float, ...], tuple[float, ...]]]) -> None:
        """Move target copy k to poses[k]: (centre, orientation (x, y, z, w))."""
        for body, (centre, quat) in zip(self.targets, poses, strict=True):
            p.resetBasePositionAndOrientation(body, centre, quat, physicsClientId=self.client)

    def cast(self, origins: np.ndarray, ends: np.ndarray, mask: int) -> np.ndarray:
        """Hit fraction along each ray (1.0 for a miss) on what `mask` lets through."""
        return batch_fractions(self.client, origins, ends, mask)

    def close(self) -> None:
        if self.client >= 0:
            p.disconnect(physicsClientId=self.client)
            self.client = -1
