"""The bench with the real firmware mocks and drivers: every figure comes through the byte path."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.emulator.bench import Bench
from dcl_hil.scenario import Scenario, load_scenario
from tests.test_emulator_bench import traction, wrap
from tests.test_emulator_world import analytic_range, posts, quiet_lidar


def scans(bench: Bench, mode: str, count: int) -> list:
    lidar = RPLidar(bench.ports["robot1"]["lidar"], clock=lambda: bench.now)
    lidar.start_scan(mode)
    out: list = []
    while len(out) < count:
        bench.step()
        out.extend(lidar.poll())
    return out


@pytest.mark.parametrize("mode", ["Sensitivity", "Standard"])
def test_lidar_driver_sees_the_room_and_robot2_where_ground_truth_puts_them(mode: str) -> None:
    s = quiet_lidar(load_scenario("bench-static"))
    with Bench(s) as bench:
        # the first two revolutions: partial, and the ultra offset model still warming up
        got = scans(bench, mode, 5)[2:]
        x, y, th = bench.world.pose("robot1")
        r2 = bench.world.pose("robot2")
    ox, oy = x + 0.08 * math.cos(th), y + 0.08 * math.sin(th)
    cyl = [*posts(s), (r2[0], r2[1], 0.06)]
    for scan in got:
        ok = scan.valid
        assert ok.mean() > 0.98 and len(scan.range) > (700 if mode == "Sensitivity" else 180)
        expect = analytic_range(s, (ox, oy), th + scan.angle[ok], cyl)
        resid = np.abs(scan.range[ok] - expect)
        # distances in whole mm (capsules) or 1/4 mm; bearings in 1/64° and the optical-offset model
        assert np.median(resid) < 2e-3 and np.percentile(resid, 95) < 0.01
        px = ox + scan.range[ok] * np.cos(th + scan.angle[ok])
        py = oy + scan.range[ok] * np.sin(th + scan.angle[ok])
        near = np.hypot(px - r2[0], py - r2[1])
        on = near < 0.15
        # on robot 2's 12 cm cylinder (its silhouette edges carry the ultra capsules' offset error)
        assert on.sum() >= (5 if mode == "Sensitivity" else 1)  # 0.46° vs 1.83° spacing
        assert np.all(np.abs(near[on] - 0.06) < 0.015)
        if mode == "Standard":
            continue  # one or two points on the arc: too few to fit
        # a circle of the known radius fitted to the arc is centred on robot 2's ground truth
        ax, ay = px[on], py[on]
        fit = least_squares(
            lambda c, ax=ax, ay=ay: np.hypot(ax - c[0], ay - c[1]) - 0.06, [ax.mean(), ay.mean()]
        )
        assert math.hypot(fit.x[0] - r2[0], fit.x[1] - r2[1]) < 0.01


def test_lidar_noise_reaches_the_driver_as_configured_and_only_once() -> None:
    s = quiet_lidar(load_scenario("bench-static"), range_sigma=0.02)
    with Bench(s) as bench:
        got = scans(bench, "Sensitivity", 5)[2:]
        x, y, th = bench.world.pose("robot1")
        r2 = bench.world.pose("robot2")
    ox, oy = x + 0.08 * math.cos(th), y + 0.08 * math.sin(th)
    cyl = [*posts(s), (r2[0], r2[1], 0.06)]
    resid = np.concatenate(
        [
            sc.range[sc.valid] - analytic_range(s, (ox, oy), th + sc.angle[sc.valid], cyl)
            for sc in got
        ]
    )
    resid = resid[np.abs(resid) < 0.1]  # drop the silhouette edges of posts and robot 2
    assert len(resid) > 2000
    assert abs(np.mean(resid)) < 0.002 and np.std(resid) == pytest.approx(0.02, rel=0.1)


def test_md49_driver_counts_integrate_to_ground_truth_and_commands_move_the_robot() -> None:
    s = traction(
        load_scenario(), ideal_wheels=True, slip_sigma=0.0, lateral_friction=1.5, max_torque=0.5
    )
    with Bench(s, 0) as bench:
        drivers = {
            n: MD49(bench.ports[n]["md49"], clock=lambda: bench.now) for n in ("robot1", "robot2")
        }
        ticks: dict[str, list] = {n: [] for n in drivers}
        next_poll = 0.0
        for t in bench:
            if t >= next_poll - 1e-9:
                for d in drivers.values():
                    d.start_read_encoders()
                next_poll += 1 / 6
            for n, d in drivers.items():
                sample = d.collect()
                if sample is not None:
                    ticks[n].append(sample)
        gts = {n: bench.ground_truth.track(n) for n in drivers}
        assert not bench.autopilots["robot1"].host_in_control  # polling alone does not take over
    for n, samples in ticks.items():
        assert len(samples) >= 128
        r = s.robot(n).wheels
        c = 2 * math.pi * r.diameter / 2 / 980
        x, y, th = (s.trial(0).initial[n].x, s.trial(0).initial[n].y, s.trial(0).initial[n].theta)
        worst = 0.0
        for a, b in itertools.pairwise(samples):
            dl, dr = (b.left - a.left) * c, (b.right - a.right) * c
            ds, dth = (dl + dr) / 2, (dr - dl) / r.track
            x, y = x + ds * math.cos(th + dth / 2), y + ds * math.sin(th + dth / 2)
            th += dth
            gx, gy, gth = gts[n].at(b.device_time)
            worst = max(worst, math.hypot(x - gx, y - gy))
        assert worst < 0.03 and abs(wrap(th - gth)) < 0.01

    # a host's speed commands take over and drive the robot through the board's ramp
    with Bench(load_scenario("bench-static"), 0) as bench:
        md49 = MD49(bench.ports["robot2"]["md49"], clock=lambda: bench.now)
        for _ in range(10):
            md49.set_speeds(128 + 40, 128 + 40)  # mode 0, both wheels forward
            bench.run(bench.now + 0.2)
        x0 = bench.world.pose("robot2")[0]
        for _ in range(10):
            md49.set_speeds(128 + 40, 128 + 40)
            bench.run(bench.now + 0.2)
        x1 = bench.world.pose("robot2")[0]
        assert bench.autopilots["robot2"].host_in_control
    v = 40 * 122 * 2 * math.pi / 60 / 127 * 0.0625
    assert x0 - x1 == pytest.approx(v * 2.0, rel=0.05)  # robot 2 faces -x


def can_variant(s: Scenario) -> Scenario:
    r2 = s.robot("robot2")
    r2 = dataclasses.replace(r2, encoders=dataclasses.replace(r2.encoders, transport="can"))
    return dataclasses.replace(s, robots=(s.robot("robot1"), r2))


def test_can_transport_delivers_wheel_ticks_at_6_hz() -> None:
    s = can_variant(traction(load_scenario(), slip_sigma=0.0))
    with Bench(s, 1) as bench:
        reader = CanWheelEncoder(bench.can["robot2"])
        got = []
        for _ in bench:
            got.extend(reader.poll())
            if bench.now > 3.0:
                break
        src = bench.wheel_sources["robot2"]
        latest = got[-1]
        ql, qr = src.wheel_angles(latest.device_time if latest.device_time else latest.stamp)
    assert "can" not in bench.ports["robot2"] and "robot1" not in bench.can
    stamps = np.array([g.stamp for g in got])
    assert np.allclose(np.diff(stamps), 1 / 6, atol=1e-3)
    assert latest.left == math.floor(ql * 980 / (2 * math.pi)) and latest.right == math.floor(
        qr * 980 / (2 * math.pi)
    )
    assert reader.lost == 0


def _fingerprint(seed: int | None) -> tuple:
    with Bench(load_scenario(), 2, seed=seed) as bench:
        scan = scans(bench, "Sensitivity", 4)
        md49 = MD49(bench.ports["robot2"]["md49"], clock=lambda: bench.now)
        md49.start_read_encoders()
        bench.run(bench.now + 0.1)
        tick = md49.collect()
        crcs = tuple(link.crc for links in bench.links.values() for link in links.values())
        gt = bench.ground_truth.track("robot1")
        return crcs, scan[-1].range.tobytes(), (tick.left, tick.right), gt.x.tobytes()


def test_same_seed_gives_the_same_bytes_on_every_wire() -> None:
    a, b, c = _fingerprint(None), _fingerprint(None), _fingerprint(99)
    assert a == b
    assert a[0] != c[0] and a[1] != c[1]  # other noise on the lidar wire
    assert a[3] == c[3]  # same physics
