"""Lidar rays in the ray-only client: the own robot unseen, targets at their circles' distances,
and the same scans as the full PyBullet cast of the physics client up to the documented bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dcl_hil.emulator.bullet import pybullet as p
from dcl_hil.emulator.geometry import POST_SIDES
from dcl_hil.emulator.rays import MAX_RAYS, batch_fractions
from dcl_hil.emulator.world import World, rotation_matrices
from dcl_hil.scenario import load_scenario

LENGTH = 12.5  # max_range + CAST_MARGIN, as the lidar casts
C = math.cos(math.pi / POST_SIDES)
POLYGON = (1 - C) / (1 + C)  # the prism's radial error as a fraction of the radius (±0.24 %)
BULLET_SHORT = 0.008  # Bullet's convex cast of a GEOM_CYLINDER read up to 7.1 mm short (a trial)
PRISM_SHORT = 0.001  # the prism reads ≤ 0.14 mm inside the circle, more at grazing incidence
EDGE = 0.002  # rays this close to a target's silhouette may meet it in one model and not the other


def fan(world: World, robot: str, n: int, dz: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """n horizontal rays from the robot's lidar mount at bearings −π … π from its heading."""
    x, y, th = world.pose(robot)
    mount = world.scenario.robot(robot).lidar
    origin = np.array([x + mount.x * math.cos(th), y + mount.x * math.sin(th), mount.z + dz])
    a = th + np.linspace(-math.pi, math.pi, n, endpoint=False)
    o = np.tile(origin, (n, 1))
    return o, o + LENGTH * np.column_stack([np.cos(a), np.sin(a), np.zeros(n)])


def drive(world: World, steps: int, seed: int) -> None:
    """Every robot at random wheel speeds: they turn, move and rock on their casters."""
    rng = np.random.default_rng(seed)
    for body in world.robots.values():
        body.set_wheel_speeds(*rng.uniform(-4.0, 4.0, 2))
    for _ in range(steps):
        world.step()


def test_the_own_robot_never_appears_in_its_own_scan() -> None:
    s = load_scenario("team", robots=2)
    world = World(s, s.trial(0))
    try:
        own, other = (world.robots[n].group for n in ("robot1", "robot2"))
        o, e = fan(world, "robot1", 720)
        back = np.abs(np.linspace(-math.pi, math.pi, 720, endpoint=False)) > math.pi - 0.3
        mine = world.cast_bullet(o, e, other) * LENGTH  # robot 1 seen: its own target, 2 cm away
        assert np.all(mine[back] < 0.15)
        for _ in range(3):
            scan = world.cast(o, e, own) * LENGTH
            assert np.all(scan > 0.3)  # nothing of robot 1 (its target reads 0.02–0.14 m)
            drive(world, 60, seed=world.steps)
            o, e = fan(world, "robot1", 720)
    finally:
        world.close()


def test_another_robots_target_reads_at_its_circles_distance() -> None:
    s = load_scenario("team", robots=2)
    world = World(s, s.trial(0))
    try:
        target = s.robot("robot2").target
        r, own = target.diameter / 2, world.robots["robot1"].group
        centre = np.array(world.robots["robot2"].target_pose()[0])
        # a direction from which nothing static stands within 1.5 m of the target
        a = np.linspace(0, 2 * math.pi, 36, endpoint=False)
        u = np.column_stack([np.cos(a), np.sin(a), np.zeros(36)])
        free = world.cast(centre + 0.2 * u, centre + 1.7 * u, own) == 1.0
        assert free.any()
        u = -u[np.argmax(free)]  # towards the target from there
        n = np.array([-u[1], u[0], 0.0])
        b = np.linspace(-0.8 * r, 0.8 * r, 17)  # incidence ≤ 53°: cos ≥ 0.6
        o = centre - 1.5 * u + b[:, None] * n
        dist = world.cast(o, o + LENGTH * u, own) * LENGTH
        expect = 1.5 - np.sqrt(r * r - b * b)
        assert np.max(np.abs(dist - expect)) <= POLYGON * r / 0.6 + 5e-5
        # the target's height: a ray 1 cm over its top passes, 1 cm under it hits
        top = centre[2] + target.height / 2
        lift = np.array([[0.0, 0.0, 1.0]])
        over, under = (
            world.cast(o[8:9] + z * lift, o[8:9] + z * lift + LENGTH * u, own)
            for z in (top + 0.01 - o[8, 2], top - 0.01 - o[8, 2])
        )
        assert over[0] * LENGTH > 1.6 and under[0] * LENGTH == pytest.approx(1.5 - r, abs=1e-3)
    finally:
        world.close()


def near_targets(world: World, o: np.ndarray, e: np.ndarray, dist: np.ndarray, own: int):
    """Per ray: how far (in the plane) its line passes from the nearest other target's edge, and
    whether its hit lies on another target."""
    d = (e - o)[:, :2] / np.linalg.norm((e - o)[:, :2], axis=1)[:, None]
    edge, on = np.full(len(o), np.inf), np.zeros(len(o), bool)
    hit = o[:, :2] + d * dist[:, None]
    for body in world.robots.values():
        if body.group == own or body.target_offset is None:
            continue
        c, r = np.array(body.target_pose()[0][:2]), body.config.target.diameter / 2
        w = c - o[:, :2]
        edge = np.minimum(edge, np.abs(np.abs(w[:, 0] * d[:, 1] - w[:, 1] * d[:, 0]) - r))
        on |= np.hypot(*(hit - c).T) < r + 0.005
    return edge, on


@pytest.mark.parametrize(("name", "robots"), [("team", 4), ("paper-experiment", None)])
def test_fast_rays_agree_with_the_full_pybullet_cast(name: str, robots: int | None) -> None:
    s = load_scenario(name, robots=robots) if robots else load_scenario(name)
    world = World(s, s.trial(0))
    try:
        seen_targets = 0
        for rep in range(4):
            drive(world, 90, seed=rep)
            for robot, body in world.robots.items():
                if s.robot(robot).lidar is None:
                    continue
                o, e = fan(world, robot, 1440)
                fast = world.cast(o, e, body.group) * LENGTH
                full = world.cast_bullet(o, e, body.group) * LENGTH
                assert world._placed_step == world.steps  # the ray client answered
                edge, on = near_targets(world, o, e, fast, body.group)
                seen_targets += int(on.sum())
                edge = edge < EDGE
                delta = fast - full
                assert np.all((delta >= -PRISM_SHORT) & (delta <= BULLET_SHORT) | edge), rep
                assert np.mean(delta == 0.0) > 0.9  # the static mesh: the same triangles
    finally:
        world.close()
    assert seen_targets > 20  # the comparison did include other robots' targets


def test_rotation_matrices_are_the_entrywise_formula_to_the_bit() -> None:
    rng = np.random.default_rng(5)
    q = rng.normal(size=(2000, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    x, y, z, w = q.T
    ref = np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)
    assert np.array_equal(rotation_matrices(q), ref)


def test_fractions_are_bullets_and_a_miss_reads_one() -> None:
    """`batch_fractions` reads Bullet's fraction as it is: Bullet reports a miss as object -1
    with fraction 1.0 (what the fraction would be tested against otherwise), in both clients,
    in one batch or over the 16383-ray cap."""
    s = load_scenario("team", robots=4)
    world = World(s, s.trial(0))
    try:
        drive(world, 30, seed=2)
        rng = np.random.default_rng(4)
        n = MAX_RAYS + 500
        o = np.column_stack([rng.uniform(-6, 6, (n, 2)), rng.uniform(0.05, 1.0, n)])
        e = o + rng.normal(size=(n, 3)) * [8.0, 8.0, 0.5]
        world.cast(o[:1], e[:1], world.robots["robot1"].group)  # makes the ray client
        for client in (world.client, world._rays.client):
            hits = p.rayTestBatch(o[:MAX_RAYS], e[:MAX_RAYS], numThreads=1, physicsClientId=client)
            uid = np.array([h[0] for h in hits])
            fraction = np.array([h[2] for h in hits])
            assert 0.1 < np.mean(uid < 0) < 0.9  # hits and misses both
            assert np.all(fraction[uid < 0] == 1.0) and np.all(fraction[uid >= 0] < 1.0)
            got = batch_fractions(client, o, e, -1)
            ref = np.concatenate(
                [
                    [h[2] if h[0] >= 0 else 1.0 for h in p.rayTestBatch(o[a:b], e[a:b],
                     numThreads=1, physicsClientId=client)]
                    for a, b in ((0, MAX_RAYS), (MAX_RAYS, n))
                ]
            )  # fmt: skip
            assert np.array_equal(got, ref)
    finally:
        world.close()
