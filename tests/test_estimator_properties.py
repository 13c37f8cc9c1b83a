"""Property: whatever mix of valid and invalid events a method is fed, it never raises, its
belief stays finite, symmetric and positive semi-definite, and every event is counted once.

Every method is fed the same hypothesis-drawn sequences: bad times (NaN, ±inf, beyond the
messages' int64 ns, jumps past a day), non-finite values, R of every wrong shape, asymmetric,
tiny or huge, unknown robot and landmark ids, zero and negative ranges, huge velocities.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dcl_hil.estimator import DEPLOYED, METHODS, create
from dcl_hil.estimator.ekf import OUTCOMES
from dcl_hil.estimator.events import (
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.validate import REASONS

ALL_METHODS = [*METHODS, *DEPLOYED.values()]
ROBOTS = (1, 2)
LANDMARKS = {5: (2.0, 1.0), 6: (-1.0, 3.0)}
R_OK = np.diag([0.05**2, 0.02**2])

bad_times = st.sampled_from([math.nan, math.inf, -math.inf, 1e10, -1e10, 9.3e9, 1e300, -1e300])
times = st.one_of(st.floats(0.0, 30.0), bad_times, st.floats(1e5, 1e9))  # the last: jumps
robots = st.sampled_from([1, 1, 2, 2, 3, 70000, -1])
speeds = st.one_of(st.floats(-2.0, 2.0), st.sampled_from([math.nan, math.inf, 1e200, -150.0]))
ranges = st.one_of(st.floats(0.05, 12.0), st.sampled_from([0.0, -3.0, math.nan, 1e5, 1e300]))
bearings = st.one_of(st.floats(-math.pi, math.pi), st.sampled_from([math.nan, 1e300, -7.0]))
covariances = st.one_of(
    st.just(R_OK),
    st.floats(1e-6, 1.0).map(lambda s: s * np.eye(2)),
    st.sampled_from([
        1e-160 * np.eye(2), 1e300 * np.eye(2), 1e7 * np.eye(2), -R_OK, np.float64(0.01), 0.01,
        0.01 * np.eye(3), np.array([[0.01, 0.001], [0.0, 0.01]]),
        np.array([[0.01, 0.2], [0.2, 0.01]]),
        np.full((2, 2), math.nan), [[0.01, 0.0], [0.0, 0.01]], None, "R",
    ]),
)  # fmt: skip

odometry = st.builds(OdometryInput, robots, times, speeds, speeds)
landmarks = st.builds(
    LandmarkObservation, robots, times, st.sampled_from([5, 6, 99, 70000]), ranges, bearings,
    covariances,
)  # fmt: skip
detections = st.builds(RobotObservation, robots, robots, times, ranges, bearings, covariances)
events = st.lists(st.one_of(odometry, odometry, landmarks, detections), max_size=30)
configs = st.builds(
    FilterConfig,
    gate=st.sampled_from([None, 9.21034037197618]),
    input_mode=st.sampled_from(["hold", "interval"]),
    landmarks=st.just(LANDMARKS),
)


def _initial() -> dict:
    return {
        1: (np.array([0.0, 0.0, 0.1]), np.diag([0.01, 0.02, 0.005])),
        2: (np.array([2.5, 1.0, -0.4]), np.diag([0.03, 0.01, 0.002])),
    }


def _check_belief(method) -> None:
    for r in ROBOTS:
        x, P = method.estimate(r)
        assert np.isfinite(x).all() and np.isfinite(P).all(), (r, x, P)
        assert np.array_equal(P, P.T), P
        assert np.linalg.eigvalsh(P).min() >= 0.0, P
    if hasattr(method, "covariance"):  # a joint filter: the cross blocks too
        joint = np.block([[method.covariance(a, b) for b in ROBOTS] for a in ROBOTS])
        assert np.isfinite(joint).all() and np.array_equal(joint, joint.T)
        assert np.linalg.eigvalsh(joint).min() >= -1e-12 * np.abs(joint).max(), joint
    if hasattr(method, "cross_covariance"):  # DCL: the factors
        assert np.isfinite(method.cross_covariance(1, 2)).all()


def _check_accounting(method, fed: dict[str, int]) -> None:
    acc = method.accounting
    reasons = acc.rejections()
    for kind, n in fed.items():
        counts = acc.counts[kind]
        assert set(counts) <= set(OUTCOMES)
        assert counts["received"] == n
        assert sum(counts.values()) - counts["received"] == n, (kind, counts)  # one outcome each
        assert counts["lost"] == 0  # a perfect link loses nothing
        assert set(reasons.get(kind, {})) <= set(REASONS)
        assert sum(reasons.get(kind, {}).values()) == counts["rejected"], (kind, reasons)


@pytest.mark.parametrize("name", ALL_METHODS)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(config=configs, sequence=events)
def test_any_events_leave_a_healthy_belief_and_exact_accounting(name, config, sequence):
    method = create(name, _initial(), 0.0, config)
    fed = dict.fromkeys(("odometry", "landmark", "robot"), 0)
    kind = {OdometryInput: "odometry", LandmarkObservation: "landmark", RobotObservation: "robot"}
    for ev in sequence:
        method.process(ev)
        fed[kind[type(ev)]] += 1
        _check_belief(method)
    if hasattr(method, "flush"):  # past every accepted stamp: nothing is left in flight
        method.flush(2e9)
    _check_accounting(method, fed)
