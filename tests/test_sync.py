"""The odometry buffer (pose and input at any time, paper eq. 10 past the last sample) against
analytic motion."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.sync import Extrapolation, Insert, OdometryBuffer, integrate_arc
from dcl_hil.samples import Odometry

DT = 1.0 / 6.0


def samples(v_of_t, w_of_t, n=12, t0=0.0):
    """Odometry samples from an analytic input: interval means (exact by fine integration)."""
    pose = np.zeros(3)
    out = []
    for k in range(1, n + 1):
        ta, tb = t0 + (k - 1) * DT, t0 + k * DT
        fine = np.linspace(ta, tb, 2001)
        mid = 0.5 * (fine[1:] + fine[:-1])
        v, w = v_of_t(mid), w_of_t(mid)
        for vi, wi in zip(v, w, strict=True):
            pose = integrate_arc(pose, vi, wi, (tb - ta) / 2000)
        out.append(
            Odometry(
                t=tb,
                dt=DT,
                v=float(v.mean()),
                w=float(w.mean()),
                x=pose[0],
                y=pose[1],
                theta=pose[2],
            )
        )
    return out


def const(value):
    return lambda t: np.full_like(t, value)


def analytic_pose(v, w, t):
    return integrate_arc(np.zeros(3), v, w, t)


@pytest.mark.parametrize("mode", list(Extrapolation))
@pytest.mark.parametrize(("v", "w"), [(0.3, 0.0), (0.25, 0.8)])
def test_pose_at_matches_straight_line_and_constant_turn(mode, v, w):
    buf = OdometryBuffer(extrapolation=mode)
    for s in samples(const(v), const(w)):
        buf.add(s)
    for t in np.linspace(0.0, 12 * DT + 0.15, 37):  # inside, at, and past the samples
        assert np.allclose(buf.pose_at(t), analytic_pose(v, w, t), atol=1e-9), (mode, t)
        seg = buf.velocity_at(t)
        assert math.isclose(seg.v, v, abs_tol=1e-9) and math.isclose(seg.w, w, abs_tol=1e-9)


def test_paper_eq10_extrapolation_and_noise_inflation():
    buf = OdometryBuffer(extrapolation="paper_end")
    buf.add(Odometry(t=1.0, dt=DT, v=0.2, w=0.1))
    buf.add(Odometry(t=1.0 + DT, dt=DT, v=0.3, w=0.4))
    t_e, t_l = 1.0 + DT, 1.0 + DT + 0.6 * DT
    seg = buf.velocity_at(t_l)
    # u(t_L) = u(t_E) + (u(t_E) − u(t_E − Δt_E)) (t_L − t_E)/Δt_E
    assert math.isclose(seg.v, 0.3 + (0.3 - 0.2) * 0.6) and math.isclose(seg.w, 0.4 + 0.3 * 0.6)
    assert seg.extrapolated and math.isclose(seg.t0, t_e)
    assert math.isclose(seg.var_factor, 1.6**2 + 0.6**2)  # ≈ 2.9 σ² at α = 0.6 (reference)
    mean = OdometryBuffer(extrapolation="paper_mean")
    for s in buf.samples:
        mean.add(s)
    assert math.isclose(mean.velocity_at(t_l).v, 0.5 * (0.3 + 0.36))


def test_midpoint_extrapolation_is_exact_under_constant_acceleration():
    a = 0.3
    data = samples(lambda t: a * t, const(0.0), n=6)
    t_e = data[-1].t
    t_l = t_e + 0.6 * DT
    true_mean = a * 0.5 * (t_e + t_l)  # mean velocity over [t_E, t_L]
    errs = {}
    for mode in Extrapolation:
        buf = OdometryBuffer(extrapolation=mode)
        for s in data:
            buf.add(s)
        errs[mode] = abs(buf.segments(t_e, t_l)[0].v - true_mean)
    assert errs[Extrapolation.MIDPOINT] < 1e-9
    # as printed, eq. 10 lags by a(1 − α)Δt_E/2; holding lags by a(Δt_E/2 + δ/2)
    assert math.isclose(errs[Extrapolation.PAPER_END], a * 0.4 * DT / 2, rel_tol=1e-6)
    assert errs[Extrapolation.HOLD] > errs[Extrapolation.PAPER_END]


def test_segments_cover_the_interval_and_integrate_the_distance():
    v_of_t = lambda t: 0.2 + 0.1 * np.sin(t)  # noqa: E731
    buf = OdometryBuffer()
    for s in samples(v_of_t, const(0.0)):
        buf.add(s)
    t0, t1 = 0.05, 12 * DT - 0.01
    segs = buf.segments(t0, t1)
    assert math.isclose(segs[0].t0, t0) and math.isclose(segs[-1].t1, t1)
    assert all(math.isclose(a.t1, b.t0) for a, b in itertools.pairwise(segs))
    assert len(segs) == 12 and not any(s.extrapolated for s in segs)
    assert [s.interval for s in segs] == [DT] * 12
    whole = buf.segments(DT, 11 * DT)  # on sample stamps the interval means are exact
    distance = sum(s.v * (s.t1 - s.t0) for s in whole)
    fine = np.linspace(DT, 11 * DT, 20001)
    assert abs(distance - np.trapezoid(v_of_t(fine), fine)) < 1e-8
    past = buf.segments(12 * DT - 0.01, 12 * DT + 0.05)
    assert [s.extrapolated for s in past] == [False, True]


def test_out_of_order_duplicates_late_and_nonfinite():
    data = samples(const(0.3), const(0.5))
    ordered = OdometryBuffer()
    for s in data:
        assert ordered.add(s) is Insert.APPENDED
    shuffled = OdometryBuffer()
    rng = random.Random(3)
    results = [shuffled.add(s) for s in rng.sample(data, len(data))]
    assert Insert.OUT_OF_ORDER in results
    assert [s.t for s in shuffled.samples] == [s.t for s in ordered.samples]
    for t in np.linspace(0.0, 2.2, 23):
        assert np.allclose(shuffled.pose_at(t), ordered.pose_at(t))
    assert shuffled.add(data[3]) is Insert.DUPLICATE and len(shuffled) == len(data)
    assert shuffled.add(Odometry(t=5.0, dt=DT, v=math.nan, w=0.0)) is Insert.NONFINITE
    assert shuffled.add(Odometry(t=5.0, dt=0.0, v=0.1, w=0.0)) is Insert.NONFINITE
    small = OdometryBuffer(capacity=4)
    for s in data[4:8]:
        small.add(s)
    assert small.add(data[0]) is Insert.TOO_OLD
    assert small.add(data[9]) is Insert.APPENDED and small.samples[0].t == data[5].t
    assert small.counts["too_old"] == 1


def test_empty_buffer_and_bad_config():
    with pytest.raises(LookupError, match="no encoder sample"):
        OdometryBuffer().pose_at(1.0)
    with pytest.raises(ConfigError, match="extrapolation"):
        OdometryBuffer(extrapolation="cubic")
