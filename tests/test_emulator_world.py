"""The PyBullet world and its sources, checked against geometry computed independently here."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dcl_hil.drivers.encoder.md49_protocol import RAD_S_PER_UNIT
from dcl_hil.emulator.autopilot import mode0_speed_byte, set_speed_frames
from dcl_hil.emulator.bench import Bench
from dcl_hil.emulator.geometry import POST_SIDES
from dcl_hil.scenario import Scenario, load_scenario
from tests.emulator_fakes import decode_fake_lidar, fake_devices


def quiet_lidar(s: Scenario, **changes) -> Scenario:
    sensor = dataclasses.replace(s.lidar, range_sigma=0.0, angle_sigma_deg=0.0, dropout=0.0)
    return dataclasses.replace(s, lidar=dataclasses.replace(sensor, **changes))


def analytic_range(s: Scenario, origin, bearing: np.ndarray, cylinders) -> np.ndarray:
    """2-D ray cast at the lidar's height: walls, box obstacles, landmark posts, robot cylinders."""
    ox, oy = origin
    dx, dy = np.cos(bearing), np.sin(bearing)
    best = np.full(len(bearing), np.inf)

    def segment(ax, ay, bx, by):
        ex, ey = bx - ax, by - ay
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((ax - ox) * ey - (ay - oy) * ex) / den
            u = ((ax - ox) * dy - (ay - oy) * dx) / den
        ok = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
        np.minimum(best, np.where(ok, t, np.inf), out=best)

    w, ln = s.room.width, s.room.length
    for a, b in [((0, 0), (w, 0)), ((w, 0), (w, ln)), ((w, ln), (0, ln)), ((0, ln), (0, 0))]:
        segment(*a, *b)
    for box in s.room.obstacles:
        c, si = math.cos(box.yaw), math.sin(box.yaw)
        corners = [
            (box.x + c * u - si * v, box.y + si * u + c * v)
            for u, v in [(-1, -1), (1, -1), (1, 1), (-1, 1)]
            for u, v in [(u * box.size_x / 2, v * box.size_y / 2)]
        ]
        for i in range(4):
            segment(*corners[i], *corners[(i + 1) % 4])
    for cx, cy, r in cylinders:
        fx, fy = ox - cx, oy - cy
        bq = fx * dx + fy * dy
        disc = bq * bq - (fx * fx + fy * fy - r * r)
        with np.errstate(invalid="ignore"):
            t = -bq - np.sqrt(disc)
        np.minimum(best, np.where((disc >= 0) & (t > 0), t, np.inf), out=best)
    return best


def posts(s: Scenario):
    return [(lm.x, lm.y, lm.diameter / 2) for lm in s.landmarks]


def test_rays_see_walls_posts_and_robot2_at_their_geometric_distances() -> None:
    s = quiet_lidar(load_scenario("bench-static"))
    with Bench(s, devices=fake_devices) as bench:
        src = bench.lidar_sources["robot1"]
        angle_cw = np.linspace(0, 2 * math.pi, 720, endpoint=False)
        dist, quality = src.ranges(np.zeros(720), angle_cw)
        x, y, th = bench.world.pose("robot1")
        mount = s.robot("robot1").lidar
        origin = (x + mount.x * math.cos(th), y + mount.x * math.sin(th))
        r2 = bench.world.pose("robot2")
        cyl = [*posts(s), (r2[0], r2[1], s.robot("robot2").target.diameter / 2)]
        expect = analytic_range(s, origin, th - angle_cw, cyl)
    assert np.all(quality[dist > 0] > 0) and np.all(dist > 0)
    # polygon posts err by at most ±0.24 % of r; everything else is exact up to float and pose noise
    tol = 1e-3 + 0.1 * (1 - math.cos(math.pi / POST_SIDES))
    assert np.max(np.abs(dist - expect)) < tol


def test_lidar_bytes_through_the_wire_show_robot2_where_ground_truth_puts_it() -> None:
    s = quiet_lidar(load_scenario("bench-static"))
    with Bench(s, devices=fake_devices) as bench:
        port = bench.ports["robot1"]["lidar"]
        port.timeout = 0
        data = bytearray()
        for _ in bench:
            data += port.read(1 << 16)
        gt1, gt2 = (bench.ground_truth.track(n) for n in ("robot1", "robot2"))
    angle_cw, dist = decode_fake_lidar(bytes(data))
    assert len(dist) > 5000  # 6 s at the standard rate, paced by the 115200-baud wire
    x, y, th = gt1.x[-1], gt1.y[-1], gt1.theta[-1]
    ox, oy = x + 0.08 * math.cos(th), y + 0.08 * math.sin(th)
    px, py = ox + dist * np.cos(th - angle_cw), oy + dist * np.sin(th - angle_cw)
    near = np.hypot(px - gt2.x[-1], py - gt2.y[-1])
    # the points on robot 2's 12 cm cylinder lie on its surface, around its ground-truth centre
    on = near < 0.15
    assert on.sum() > 20
    assert np.allclose(near[on], 0.06, atol=0.002)


def test_noise_model_statistics() -> None:
    s = quiet_lidar(load_scenario("bench-static"), range_sigma=0.02, dropout=0.1)
    clean = quiet_lidar(load_scenario("bench-static"))
    angles = np.tile(np.linspace(0, 2 * math.pi, 400, endpoint=False), 20)
    with Bench(s, devices=fake_devices) as noisy, Bench(clean, devices=fake_devices) as ref:
        d, _ = noisy.lidar_sources["robot1"].ranges(np.zeros(len(angles)), angles)
        d0, _ = ref.lidar_sources["robot1"].ranges(np.zeros(len(angles)), angles)
    kept = d > 0
    assert abs((~kept).mean() - 0.1) < 0.02
    err = (d - d0)[kept]
    assert abs(err.mean()) < 0.002 and abs(err.std() - 0.02) < 0.002


def test_beam_angle_noise_perturbs_the_ray_direction_not_the_reported_angle() -> None:
    s = quiet_lidar(load_scenario("bench-static"), beam_angle_sigma_deg=2.0)
    with Bench(s, devices=fake_devices) as bench:
        # robot 1 faces +x; at cw angle pi/2 the ray points at the y=0 wall 2 m away, normal to it
        d, _ = bench.lidar_sources["robot1"].ranges(np.zeros(4000), np.full(4000, math.pi / 2))
    # range to a plane at normal incidence under bearing noise φ: 2/cos(φ) ≥ 2, mean ≈ 2(1 + σ²/2)
    sigma = math.radians(2.0)
    assert d.min() >= 2.0 - 1e-6
    assert np.mean(d) == pytest.approx(2.0 * (1 + sigma**2 / 2), abs=3e-4)


def test_scan_angle_noise_rotates_each_revolution_as_a_whole() -> None:
    s = quiet_lidar(load_scenario("bench-static"), angle_sigma_deg=2.0)
    angles = np.linspace(0, 2 * math.pi, 720, endpoint=False)
    with Bench(s, devices=fake_devices) as bench:
        src = bench.lidar_sources["robot1"]
        x, y, th = bench.world.pose("robot1")
        r2 = bench.world.pose("robot2")
        revolutions = []
        for _ in range(25):  # each call is one revolution: two half-turn calls, one wrap between
            d1, _ = src.ranges(np.zeros(360), angles[:360])
            d2, _ = src.ranges(np.zeros(360), angles[360:])
            revolutions.append(np.concatenate([d1, d2]))
    origin = (x + 0.08 * math.cos(th), y + 0.08 * math.sin(th))
    cyl = [*posts(s), (r2[0], r2[1], 0.06)]
    grid = np.radians(np.arange(-8, 8.001, 0.05))
    offsets = []
    for d in revolutions:  # the one rotation that explains the whole revolution
        err = [np.median(np.abs(d - analytic_range(s, origin, th - angles + g, cyl))) for g in grid]
        best = int(np.argmin(err))
        assert err[best] < 3e-3
        offsets.append(grid[best])
    offsets = np.degrees(offsets)
    assert abs(np.mean(offsets)) < 1.0 and np.std(offsets) == pytest.approx(2.0, rel=0.3)


def test_each_sample_is_cast_from_the_pose_at_its_own_step() -> None:
    s = quiet_lidar(load_scenario("bench-static"))
    with Bench(s, devices=fake_devices) as bench:
        bench.ports["robot1"]["md49"].write(set_speed_frames(6.0, 9.0))  # a host drives an arc
        bench.run(2.0)
        gt = bench.ground_truth.track("robot1")
        r2 = bench.world.pose("robot2")
        t = np.arange(1.0, 2.0, 1 / 120)[:100]  # on the ground-truth grid, one sample per step
        angle_cw = np.linspace(0, 2 * math.pi, len(t), endpoint=False)
        got, _ = bench.lidar_sources["robot1"].ranges(t, angle_cw)
        now, _ = bench.lidar_sources["robot1"].ranges(np.full(len(t), 2.0), angle_cw)
    cyl = [*posts(s), (r2[0], r2[1], 0.06)]
    expect = np.empty(len(t))
    for i, ti in enumerate(t):
        x, y, th = gt.at(ti)
        origin = (x + 0.08 * math.cos(th), y + 0.08 * math.sin(th))
        expect[i] = analytic_range(s, origin, np.array([th - angle_cw[i]]), cyl)[0]
    assert gt.at(2.0)[0] - gt.at(1.0)[0] > 0.1 or abs(gt.at(2.0)[2] - gt.at(1.0)[2]) > 0.1
    assert (
        np.max(np.abs(got - expect)) < 2e-3
    )  # the chassis rocks on its casters: ≤ 1 mm at the lidar
    assert np.max(np.abs(now - got)) > 0.05  # the pose of the step matters


def test_ground_truth_rates() -> None:
    with Bench(load_scenario("bench-static"), devices=fake_devices) as bench:
        bench.run(1.0)
        gt = bench.ground_truth.track("robot2")
        ten = bench.ground_truth.downsampled("robot2", 10.0)
    assert np.allclose(np.diff(gt.t), 1 / 120)
    assert np.allclose(np.diff(ten.t), 0.1) and len(ten.t) == 11
    assert gt.at(0.5) == pytest.approx((4.0, 2.0, gt.theta[60]), abs=1e-3)
    with pytest.raises(ValueError, match="divide"):
        bench.ground_truth.downsampled("robot2", 7.0)


def test_speed_bytes() -> None:
    assert mode0_speed_byte(0.0) == 128
    assert mode0_speed_byte(10 * RAD_S_PER_UNIT) == 138
    assert mode0_speed_byte(-10 * RAD_S_PER_UNIT) == 118
    assert mode0_speed_byte(1e3) == 255 and mode0_speed_byte(-1e3) == 0
    assert set_speed_frames(0, 0) == bytes.fromhex("003180003280")


def test_a_robot_never_sees_itself_but_others_see_it() -> None:
    with Bench(load_scenario("bench-static"), devices=fake_devices) as bench:
        world = bench.world
        body = world.robots["robot1"]
        x, y, _ = world.pose("robot1")
        # a ray along the axle from the chassis centre: it would hit robot 1's left wheel
        origin = np.array([[x, y, body.axle_height]])
        end = origin + np.array([0.0, 1.0, 0.0])
        own = world.cast(origin, end, exclude_group=body.group)
        other = world.cast(origin, end, exclude_group=world.robots["robot2"].group)
    assert own[0] == 1.0  # nothing of robot 1 in the way, nothing else within 1 m
    wheels = load_scenario("bench-static").robot("robot1").wheels
    # the inner face of the left wheel: half the true track less half the wheel width
    assert other[0] == pytest.approx(wheels.true_track / 2 - wheels.width / 2, abs=1e-3)


def test_range_limits_read_as_no_return() -> None:
    s = quiet_lidar(load_scenario("bench-static"), max_range=2.0)
    far = quiet_lidar(load_scenario("bench-static"))
    angles = np.linspace(0, 2 * math.pi, 360, endpoint=False)
    with Bench(s, devices=fake_devices) as a, Bench(far, devices=fake_devices) as b:
        d, q = a.lidar_sources["robot1"].ranges(np.zeros(360), angles)
        d0, _ = b.lidar_sources["robot1"].ranges(np.zeros(360), angles)
    assert np.all((d == 0) == (d0 > 2.0)) and np.allclose(d[d > 0], d0[d > 0], atol=1e-6)
    assert np.all((q == 0) == (d == 0)) and (d == 0).sum() > 100


def test_rotation_matrices_match_pybullet() -> None:
    import pybullet as p

    from dcl_hil.emulator.world import rotation_matrices

    rng = np.random.default_rng(3)
    q = np.array([p.getQuaternionFromEuler(list(e)) for e in rng.uniform(-3, 3, (20, 3))])
    ref = np.array([np.reshape(p.getMatrixFromQuaternion(list(x)), (3, 3)) for x in q])
    assert np.allclose(rotation_matrices(q), ref, atol=1e-12)


def test_lidar_noise_belongs_to_the_sample_not_to_the_call() -> None:
    """The same samples read the same noise however they are split into `ranges` calls."""
    s = dataclasses.replace(
        load_scenario("bench-static"),
        lidar=dataclasses.replace(
            load_scenario("bench-static").lidar,
            range_sigma=0.02, angle_sigma_deg=2.0, beam_angle_sigma_deg=1.0, dropout=0.1,
        ),
    )  # fmt: skip
    n = 3 * 787 + 5  # three revolutions and a bit, several noise blocks' worth with the wraps
    t = np.arange(n) / 7874.0
    angles = (2 * math.pi * 10.0 * t) % (2 * math.pi)
    cuts = np.cumsum(np.random.default_rng(3).integers(1, 400, 60))
    cuts = cuts[cuts < n]
    with Bench(s, devices=fake_devices) as one, Bench(s, devices=fake_devices) as many:
        d1, q1 = one.lidar_sources["robot1"].ranges(t, angles)
        parts = [
            many.lidar_sources["robot1"].ranges(tk, ak)
            for tk, ak in zip(np.split(t, cuts), np.split(angles, cuts), strict=True)
        ]
    assert np.array_equal(d1, np.concatenate([p[0] for p in parts]))
    assert np.array_equal(q1, np.concatenate([p[1] for p in parts]))
    assert 0.05 < (q1 == 0).mean() < 0.2  # the noise is there


@pytest.mark.parametrize("rate", [240.0, 20.0])
def test_lidar_bytes_do_not_depend_on_the_service_rate(rate: float) -> None:
    """With the robots at rest, servicing the RPLIDAR link at any rate gives the same bytes at the
    same wire times (the host only sees them up to one service period later)."""
    from dcl_hil.drivers.rplidar.driver import RPLidar

    def trace(hz: float) -> bytes:
        with Bench(load_scenario("bench-static"), 0, lidar_service_hz=hz) as bench:
            port = bench.ports["robot1"]["lidar"]
            RPLidar(port, clock=lambda: bench.now).start_scan("Sensitivity")
            port.timeout = 0
            data = b""
            while bench.now < 2.5:
                bench.step()
                data += port.read(1 << 16)
            return data

    data, other = trace(60.0), trace(rate)
    n = min(len(data), len(other))
    assert n > 15000  # ≈ 1.7 s of ultra capsules after the spin-up
    assert data[:n] == other[:n]
