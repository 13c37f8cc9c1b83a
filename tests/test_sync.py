"""Time alignment: message_filters ApproximateTimeSynchronizer semantics (the scenarios of ROS'
test/test_approxsync.py and reference §5.3) and the odometry buffer against analytic motion."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.sync import (
    ApproximateTimeSynchronizer,
    Extrapolation,
    Insert,
    OdometryBuffer,
    integrate_arc,
)
from dcl_hil.samples import Odometry

# ------------------------------------------------------------------ synchronizer


def test_ros_equal_stamps_queue_one():
    ts = ApproximateTimeSynchronizer(2, 1, 0.1)
    for t in range(10):
        a, b = ("a", t), ("b", t)
        assert ts.add(0, a, float(t)) is None
        assert ts.add(1, b, float(t)) == (a, b)


@pytest.mark.parametrize("n", range(1, 10))
def test_ros_scrambled_sequences_queue_n(n):
    random.seed(0)
    seq0 = [("a", t, random.random()) for t in range(n)]
    seq1 = [("b", t, random.random()) for t in range(n)]
    ts = ApproximateTimeSynchronizer(2, n, 0.1)
    out = [ts.add(0, m, float(m[1])) for m in random.sample(seq0, n)]
    assert out == [None] * n
    out = [ts.add(1, m, float(m[1])) for m in random.sample(seq1, n)]
    assert set(out) == set(zip(seq0, seq1, strict=True))


@pytest.mark.parametrize("n", range(1, 10))
def test_ros_headerless_stamped_with_the_callers_clock(n):
    random.seed(0)
    now = 1000.0
    seq0 = [("a", t) for t in range(n)]
    seq1 = [("b", i) for i in range(n)]
    ts = ApproximateTimeSynchronizer(2, n, 10.0, allow_headerless=True)
    for m in random.sample(seq0, n):
        assert ts.add(0, m, now + m[1]) is None
    out = [ts.add(1, m, None, now=now) for m in seq1]
    assert set(out) == set(zip(seq0, seq1, strict=True))
    strict = ApproximateTimeSynchronizer(2, n, 10.0)
    assert strict.add(1, "x", None, now=now) is None
    assert strict.counts["headerless_rejected"] == 1 and strict.pending() == [[], []]


def test_partner_exactly_slop_away_never_pairs():
    ts = ApproximateTimeSynchronizer(2, 5, 0.05)
    ts.add(0, "a", 1.0)
    assert ts.add(1, "b", 1.05) is None  # candidate (|Δ| ≤ slop) but spread not < slop
    assert ts.add(1, "c", 1.0499) == ("a", "c")
    assert ts.pending() == [[], [1.05]]


def test_greedy_pivot_takes_the_closest_candidate_not_the_global_optimum():
    ts = ApproximateTimeSynchronizer(2, 5, 0.1)
    ts.add(0, "a1", 1.00)
    ts.add(0, "a2", 1.06)
    assert ts.add(1, "b1", 1.04) == ("a2", "b1")  # 0.02 from a2 beats 0.04 from a1
    # the optimum would be (a1, b1), (a2, b2): spreads 0.04 + 0.03 instead of 0.02 + 0.09
    assert ts.add(1, "b2", 1.09) == ("a1", "b2")
    assert ts.pending() == [[], []]


def test_three_inputs_product_order_and_strict_spread():
    ts = ApproximateTimeSynchronizer(3, 5, 0.1)
    ts.add(0, "a", 1.00)
    ts.add(2, "c", 1.09)
    # pivot on input 1 at 1.05: both others are candidates but spread 0.09 < 0.1 -> emitted
    assert ts.add(1, "b", 1.05) == ("a", "b", "c")
    ts.add(0, "a", 2.00)
    ts.add(2, "c", 2.10)
    assert ts.add(1, "b", 2.05) is None  # spread 0.10 is not < slop


def test_equal_stamp_overwrites_and_queue_evicts_smallest():
    ts = ApproximateTimeSynchronizer(2, 2, 0.01)
    ts.add(0, "old", 1.0)
    ts.add(0, "new", 1.0)
    assert ts.counts["overwritten"] == 1
    ts.add(0, "x", 2.0)
    ts.add(0, "y", 3.0)  # evicts 1.0
    assert ts.pending()[0] == [2.0, 3.0] and ts.counts["evicted"] == 1
    assert ts.add(1, "b", 1.0) is None


def test_late_message_older_than_a_full_queue_is_evicted_at_once():
    ts = ApproximateTimeSynchronizer(2, 2, 0.05)
    ts.add(1, "b_late_partner", 0.5)
    ts.add(0, "a1", 1.0)
    ts.add(0, "a2", 2.0)
    assert ts.add(0, "a_late", 0.5) is None  # stored, then evicted as the smallest stamp
    assert ts.pending() == [[1.0, 2.0], [0.5]]


def test_out_of_order_arrival_within_queue_still_pairs():
    ts = ApproximateTimeSynchronizer(2, 10, 0.05)
    lidar = [0.103, 0.203, 0.303]
    for t in reversed(lidar):
        assert ts.add(0, ("L", t), t) is None
    got = [ts.add(1, ("E", t), t) for t in (0.2, 0.3, 0.1)]
    assert got == [
        (("L", 0.203), ("E", 0.2)),
        (("L", 0.303), ("E", 0.3)),
        (("L", 0.103), ("E", 0.1)),
    ]  # output sets are not time-ordered
    assert ts.pending() == [[], []]


def test_six_and_ten_hertz_pair_count_of_the_reference():
    """Scans at k·100 ms + 3 ms, encoders at k/6 s, slop 50 ms, queue 10: 18 pairs in 3 s."""
    events = [(k * 0.1 + 0.003, 0, k) for k in range(30)] + [(k / 6, 1, k) for k in range(18)]
    ts = ApproximateTimeSynchronizer(2, 10, 0.05)
    pairs = [p for t, i, k in sorted(events) if (p := ts.add(i, (i, k, t), t)) is not None]
    assert len(pairs) == 18
    used_scans = {p[0][1] for p in pairs}
    assert len(used_scans) == 18 and all(abs(p[0][2] - p[1][2]) < 0.05 for p in pairs)


def test_synchronizer_config_errors():
    with pytest.raises(ConfigError, match="queue_size"):
        ApproximateTimeSynchronizer(2, 0, 0.1)
    with pytest.raises(ConfigError, match="slop"):
        ApproximateTimeSynchronizer(2, 1, float("nan"))


# ------------------------------------------------------------------ odometry buffer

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


def test_epsilon_policy_emits_heads_within_epsilon_and_drops_the_rest():
    from dcl_hil.estimator.sync import ApproximateEpsilonTime

    ts = ApproximateEpsilonTime(2, 5, 0.05)
    assert ts.add(0, "a0", 0.00) == []
    assert ts.add(0, "a1", 0.10) == []
    # heads 0.00 and 0.12: a0 is alone in its window and is dropped; then 0.10, 0.12 match
    assert ts.add(1, "b0", 0.12) == [("a1", "b0")]
    assert ts.counts["dropped_unsynced"] == 1
    assert ts.add(1, "b1", 0.25) == []  # waits for input 0
    assert ts.add(0, "a2", 0.30) == [("a2", "b1")]  # 0.25 + 0.05 >= 0.30: inclusive
    # heads are arrival order: a late 0.35 behind 0.50 is not reordered
    ts.add(0, "a3", 0.50)
    ts.add(0, "a_late", 0.35)
    assert ts.add(1, "b2", 0.36) == []  # oldest head is b2 (0.36): a3 outside, b2 dropped
    assert [len(q) for q in ts.queues] == [2, 0]


def test_epsilon_policy_queue_size_applies_while_an_input_is_empty():
    from dcl_hil.estimator.sync import ApproximateEpsilonTime

    ts = ApproximateEpsilonTime(2, 2, 0.01)
    for k in range(4):
        ts.add(0, k, k * 0.1)
    assert [m for _, m in ts.queues[0]] == [2, 3] and ts.counts["evicted"] == 2
    assert ts.add(1, "b", 0.305) == [(3, "b")]
