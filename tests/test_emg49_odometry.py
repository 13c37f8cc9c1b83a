"""EMG49 geometry and odometry against analytic trajectories: line, circle, spin; mapping; edges."""

from __future__ import annotations

import math

import pytest

from dcl_hil.drivers.encoder.emg49 import (
    DISCONTINUITY,
    Emg49Geometry,
    Odometer,
    count_delta,
    odometry_step,
)
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.errors import ConfigError
from dcl_hil.samples import WheelTicks
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.md49 import MD49Board
from tests.md49_harness import lockstep

B = 0.34
GEOM = Emg49Geometry(track_width=B)
C = math.pi * 0.125 / 980  # metres per count


def ticks(t, left, right, bits=32, flags=0, device_time=None):
    return WheelTicks(
        stamp=t, left=left, right=right, counter_bits=bits, flags=flags, device_time=device_time
    )


def floored_run(v_left, v_right, duration=20.0, rate=6.0, jitter=0.0):
    """Odometry from floor(angle) counts of wheels rolling at the given rim speeds."""
    wheels = AnalyticWheels.from_rim_speeds(v_left, v_right)
    odo = Odometer(GEOM)
    scale = 980 / (2 * math.pi)
    out = []
    for k in range(int(duration * rate) + 1):
        t = k / rate + (jitter * math.sin(7.3 * k) if k else 0.0)
        left, right = (math.floor(a * scale) for a in wheels.wheel_angles(t))
        sample = odo.update(ticks(t, left, right))
        if sample is not None:
            out.append(sample)
    return out


def test_meters_per_count_is_pi_d_over_cpr():
    assert GEOM.meters_per_count == (pytest.approx(0.4007e-3, rel=1e-3),) * 2


def test_count_delta_is_modular():
    assert count_delta(-(2**31) + 5, 2**31 - 5, 32) == 10
    assert count_delta(2**31 - 5, -(2**31) + 5, 32) == -10
    assert count_delta(-(2**23), 2**23 - 1, 24) == 1


def test_straight_line_within_the_quantization_bound():
    odo = floored_run(0.5, 0.5)
    last = odo[-1]
    distance = 0.5 * last.t
    assert abs(last.x - distance) <= C  # distance within one count
    assert abs(last.theta) <= C / B  # heading telescopes: within ±c/b
    assert abs(last.y) <= distance * C / B
    assert max(abs(o.v - 0.5) for o in odo) <= C * 6 + 1e-12  # one count per 1/6 s
    assert max(abs(o.w) for o in odo) <= 2 * C / B * 6


def test_circle_within_the_quantization_bound():
    vl, vr = 0.3, 0.5
    w = (vr - vl) / B
    radius = 0.5 * (vr + vl) / w
    for o in floored_run(vl, vr, duration=15.0):
        th = w * o.t
        assert abs(o.theta - th) <= 2 * C / B
        assert math.hypot(o.x - radius * math.sin(th), o.y - radius * (1 - math.cos(th))) <= (
            2 * C + 2 * radius * C / B
        )


def test_exact_arc_reproduces_a_circle_to_float_precision():
    odo = Odometer(GEOM)
    dl, dr = 300, 500  # integer counts per step: no quantization
    odo.update(ticks(0.0, 0, 0))
    for k in range(1, 61):
        last = odo.update(ticks(k / 6, dl * k, dr * k))
    ds = 0.5 * C * (dl + dr)
    dth = C * (dr - dl) / B
    th = 60 * dth
    radius = ds / dth
    assert last.theta == pytest.approx(th, abs=1e-12)
    assert last.x == pytest.approx(radius * math.sin(th), abs=1e-9)
    assert last.y == pytest.approx(radius * (1 - math.cos(th)), abs=1e-9)
    assert last.w == pytest.approx(dth * 6)


def test_spin_in_place_turns_without_moving():
    last = floored_run(-0.2, 0.2, duration=5.0)[-1]
    assert last.theta == pytest.approx(0.4 / B * last.t, abs=2 * C / B)
    assert math.hypot(last.x, last.y) <= 2 * C


def test_small_turns_fall_back_to_the_midpoint_rule_continuously():
    th, ds, dth = 0.3, 0.1, 0.9e-6
    x, y, _ = odometry_step(0.0, 0.0, th, ds, dth)  # midpoint branch
    r = ds / dth
    exact = (r * (math.sin(th + dth) - math.sin(th)), -r * (math.cos(th + dth) - math.cos(th)))
    assert x == pytest.approx(exact[0], abs=1e-10) and y == pytest.approx(exact[1], abs=1e-10)


def test_midpoint_error_is_bounded_by_dtheta_squared_over_24():
    ds, dth = 0.1, 0.2
    exact = odometry_step(0.0, 0.0, 0.0, ds, dth)
    mid = (ds * math.cos(dth / 2), ds * math.sin(dth / 2))
    chord = math.hypot(*exact[:2])
    assert abs(math.hypot(*mid) - chord) / chord == pytest.approx(dth**2 / 24, rel=0.01)


def test_swap_and_signs_map_channels_to_wheels():
    geom = Emg49Geometry(track_width=B, swap=True, right_sign=-1)
    odo = Odometer(geom)
    odo.update(ticks(0.0, 0, 0))
    # channel 1 is the right wheel and counts backward; channel 2 is the left wheel
    o = odo.update(ticks(1.0, -1000, 1000))
    assert o.v == pytest.approx(1000 * C) and o.w == pytest.approx(0.0)


def test_through_the_md49_board_with_swapped_and_inverted_wiring():
    """A world turning left, reported through mirrored wiring: odometry still turns left."""
    wheels = AnalyticWheels.from_rim_speeds(0.3, 0.5)
    board = MD49Board(wheels, swap=True, invert=(True, False))
    clock, port = lockstep(board)
    md49 = MD49(port, clock=lambda: clock.now, sleep=clock.advance)
    odo = Odometer(Emg49Geometry(track_width=B, swap=True, right_sign=-1))
    results = [odo.update(s) for s in md49.samples(13)]
    last = results[-1]
    assert last.v == pytest.approx(0.4, abs=2 * C * 6)
    assert last.w == pytest.approx(0.2 / B, abs=4 * C / B * 6)
    assert last.theta == pytest.approx(0.2 / B * (last.t - results[1].t + last.dt), abs=0.01)


def test_velocity_uses_latch_times_when_present():
    odo = Odometer(GEOM)
    odo.update(ticks(1.0, 0, 0, device_time=0.99))
    o = odo.update(ticks(1.2, 100, 100, device_time=1.19))
    assert o.dt == pytest.approx(0.2) and o.t == 1.19


def test_discontinuity_and_counter_width_change_rebaseline():
    odo = Odometer(GEOM)
    odo.update(ticks(0.0, 0, 0))
    odo.update(ticks(0.2, 100, 100))
    assert odo.update(ticks(0.4, 5, 5, flags=DISCONTINUITY)) is None
    o = odo.update(ticks(0.6, 105, 105))
    assert o.v == pytest.approx(100 * C / 0.2)
    assert odo.baselines == 2


def test_non_increasing_time_is_rejected_and_rolls_into_the_next_delta():
    odo = Odometer(GEOM)
    odo.update(ticks(1.0, 0, 0))
    assert odo.update(ticks(1.0, 50, 50)) is None
    o = odo.update(ticks(1.5, 100, 100))
    assert (odo.rejected, o.x) == (1, pytest.approx(100 * C))


def test_odometry_across_the_int32_wrap():
    odo = Odometer(GEOM)
    odo.update(ticks(0.0, 2**31 - 10, 2**31 - 10))
    o = odo.update(ticks(1.0, -(2**31) + 10, -(2**31) + 10))
    assert o.v == pytest.approx(20 * C)


@pytest.mark.parametrize(
    ("config", "field"),
    [
        ({}, "track_width"),
        ({"track_width": -0.3}, "track_width"),
        ({"track_width": 0.3, "counts_per_rev": 0}, "counts_per_rev"),
        ({"track_width": 0.3, "left_sign": 2}, "left_sign"),
        ({"track_width": 0.3, "wheel_diametre": 0.1}, "wheel_diametre"),
        ({"track_width": float("inf")}, "track_width"),  # every dθ would be 0
        ({"track_width": True}, "track_width"),
        ({"track_width": 0.3, "wheel_diameter": float("nan")}, "wheel_diameter"),
        ({"track_width": 0.3, "counts_per_rev": True}, "counts_per_rev"),
    ],
)
def test_bad_geometry_config_names_the_field(config, field):
    with pytest.raises(ConfigError) as err:
        Emg49Geometry.from_config(config)
    assert err.value.field == field


def test_per_wheel_diameters():
    geom = Emg49Geometry(track_width=B, left_diameter=0.124, right_diameter=0.126)
    cl, cr = geom.meters_per_count
    assert cr / cl == pytest.approx(0.126 / 0.124)
