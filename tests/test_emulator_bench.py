"""The lockstep bench: encoders and motors through the MD49 byte path, autopilot, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dcl_hil.drivers.encoder.md49_protocol import RAD_S_PER_UNIT
from dcl_hil.emulator.bench import Bench
from dcl_hil.scenario import Scenario, load_scenario
from tests.emulator_fakes import decode_fake_lidar, fake_devices
from tests.emulator_host import integrate, poll_encoders


def traction(s: Scenario, *, ideal_wheels: bool = False, **changes) -> Scenario:
    robots = []
    for r in s.robots:
        wheels = r.wheels
        if ideal_wheels:
            wheels = dataclasses.replace(wheels, left_scale=1.0, right_scale=1.0, track_scale=1.0)
        robots.append(
            dataclasses.replace(
                r, wheels=wheels, traction=dataclasses.replace(r.traction, **changes)
            )
        )
    return dataclasses.replace(s, robots=tuple(robots))


def wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


def odometry_error(bench: Bench, robot: str, geometry: str) -> tuple[float, float]:
    rows = poll_encoders(bench, robot, bench.duration)
    r = bench.scenario.robot(robot)
    w = r.wheels
    if geometry == "nominal":
        radii, track = (w.diameter / 2, w.diameter / 2), w.track
    else:
        radii, track = (w.true_radius("left"), w.true_radius("right")), w.true_track
    p0 = bench.trial.initial[robot]
    odo = integrate(rows, (p0.x, p0.y, p0.theta), *radii, track, r.encoders.counts_per_rev)
    gt = bench.ground_truth.track(robot)
    ref = np.array([gt.at(t) for t in rows[:, 0]])
    pos = np.hypot(odo[:, 0] - ref[:, 0], odo[:, 1] - ref[:, 1]).max()
    return float(pos), float(np.abs(wrap(odo[:, 2] - ref[:, 2])).max())


def test_counts_are_the_floor_of_the_wheel_angles() -> None:
    s = traction(load_scenario(), slip_sigma=0.0)
    with Bench(s, 0, devices=fake_devices) as bench:
        rows = poll_encoders(bench, "robot2", 1.9)  # inside the kept 2 s history
        for t_reply, left, right in rows:
            # the board latched when the command's last byte arrived, one reply (8 bytes) earlier
            t_latch = t_reply - 8 * 10 / 38400
            ql, qr = bench.wheel_sources["robot2"].wheel_angles(t_latch)
            assert (left, right) == (
                math.floor(ql * 980 / (2 * math.pi)),
                math.floor(qr * 980 / (2 * math.pi)),
            )
    assert rows[-1, 1] > 200  # it moved


def test_encoders_integrate_to_ground_truth_without_configured_errors() -> None:
    s = traction(
        load_scenario(), ideal_wheels=True, slip_sigma=0.0, lateral_friction=1.5, max_torque=0.5
    )
    with Bench(s, 0, devices=fake_devices) as bench:
        pos, heading = odometry_error(bench, "robot1", "nominal")
    # 21.6 s of driving, quantization ±1 count (0.4 mm) plus the contact's own small creep
    assert pos < 0.03 and heading < 0.01


def test_configured_wheel_errors_explain_the_odometry_drift() -> None:
    s = traction(load_scenario(), slip_sigma=0.0)
    with Bench(s, 0, devices=fake_devices) as a, Bench(s, 0, devices=fake_devices) as b:
        nominal = odometry_error(a, "robot1", "nominal")
        true = odometry_error(b, "robot1", "true")
    assert nominal[0] > 1.5 * true[0] and nominal[1] > 2 * true[1]


def test_slip_sigma_is_wheel_rotation_the_body_did_not_make() -> None:
    s = traction(load_scenario(), slip_sigma=0.05)
    with Bench(s, 0, devices=fake_devices) as bench:
        src = bench.wheel_sources["robot1"]
        ratios = []
        q_prev = c_prev = None
        for _ in bench:
            if bench.world.steps % 40 == 0:  # one encoder period at 240 Hz
                q = bench.world.wheel_span("robot1", bench.world.steps, bench.world.steps)[0].copy()
                c = np.array(src.wheel_angles(bench.now))
                if q_prev is not None and np.all(np.abs(q - q_prev) > 0.5):
                    ratios.extend((c - c_prev) / (q - q_prev))
                q_prev, c_prev = q, c
    ratios = np.array(ratios)
    assert len(ratios) > 80  # enough encoder periods for the std to within 20 %
    assert abs(ratios.mean() - 1) < 0.01 and ratios.std() == pytest.approx(0.05, rel=0.2)


def test_md49_speed_commands_drive_the_robot_and_take_over_from_the_autopilot() -> None:
    s = load_scenario("paper-experiment")
    with Bench(s, 0, devices=fake_devices) as bench:
        bench.run(1.0)
        pilot = bench.autopilots["robot2"]
        assert not pilot.host_in_control and pilot.frames_sent >= 38
        port = bench.ports["robot2"]["md49"]
        port.write(bytes([0x00, 0x31, 128 + 30, 0x00, 0x32, 128 + 40]))  # mode 0: 30 / 40 units
        bench.run(1.5)
        assert pilot.host_in_control
        sent = pilot.frames_sent
        x0, y0, th0 = bench.world.pose("robot2")
        bench.run(3.5)
        x1, y1, th1 = bench.world.pose("robot2")
        assert pilot.frames_sent == sent  # the autopilot stays silent once a host drives
    r = s.robot("robot2").wheels
    wl, wr = 30 * RAD_S_PER_UNIT, 40 * RAD_S_PER_UNIT
    v = (wl * r.true_radius("left") + wr * r.true_radius("right")) / 2
    w = (wr * r.true_radius("right") - wl * r.true_radius("left")) / r.true_track
    assert wrap(th1 - th0) == pytest.approx(w * 2.0, rel=0.05)
    chord = 2 * v / w * math.sin(w * 2.0 / 2)
    assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(chord, rel=0.05)


def test_autopilot_follows_the_scenario_profile() -> None:
    s = traction(load_scenario(), ideal_wheels=True, slip_sigma=0.0, max_torque=0.5)
    with Bench(s, 2, devices=fake_devices) as bench:
        bench.run(4.0)
        gt = bench.ground_truth.track("robot1")
    trial = s.trial(2)
    x, y, th = (trial.initial["robot1"].x, trial.initial["robot1"].y, trial.initial["robot1"].theta)
    dt = 1e-3
    for i in range(4000):
        v, w = trial.command("robot1", i * dt)
        x, y, th = (
            x + v * dt * math.cos(th + w * dt / 2),
            y + v * dt * math.sin(th + w * dt / 2),
            th + w * dt,
        )
    # speed quantization (6.3 mm/s per unit per wheel) and the 20 Hz command period
    assert math.hypot(gt.x[-1] - x, gt.y[-1] - y) < 0.05
    assert abs(wrap(gt.theta[-1] - th)) < 0.05


def _trace(seed: int | None) -> tuple[bytes, bytes, np.ndarray]:
    with Bench(load_scenario(), 1, seed=seed, devices=fake_devices) as bench:
        lidar = bench.ports["robot1"]["lidar"]
        lidar.timeout = 0
        scan = bytearray()
        rows = poll_encoders(bench, "robot2", 4.0)
        scan += lidar.read(1 << 20)
        gt = bench.ground_truth.track("robot2")
        return bytes(scan), rows.tobytes(), np.column_stack([gt.x, gt.y, gt.theta])


def test_same_seed_same_bytes_and_noise_never_touches_physics() -> None:
    a, b, c = _trace(None), _trace(None), _trace(12345)
    assert a[0] == b[0] and a[1] == b[1] and np.array_equal(a[2], b[2])
    assert len(a[0]) > 30000 and len(decode_fake_lidar(a[0])[1]) > 7000
    assert a[0] != c[0]  # other lidar noise ...
    assert np.array_equal(a[2], c[2])  # ... same physics
