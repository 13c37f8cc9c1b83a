"""Issue 10, estimators: bad input is refused and counted by every method, never raised or fused.

Each case is one reproduced failure of the issue (a raw `struct.error`, `ValueError`,
`OverflowError`, `IndexError`, a fused asymmetric or 3×3 R, a non-PSD or non-finite covariance
counted "fused", a fused zero or negative range), run on every method.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dcl_hil.estimator import DEPLOYED, METHODS, create
from dcl_hil.estimator.dcl import DCL
from dcl_hil.estimator.ekf import pose_ok
from dcl_hil.estimator.errors import MessageFormatError
from dcl_hil.estimator.events import (
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.messages import to_ns
from dcl_hil.estimator.models import ProcessNoise, predict

ALL_METHODS = [*METHODS, *DEPLOYED.values()]
R = np.diag([0.05**2, 0.02**2])
CFG = FilterConfig(gate=None, landmarks={5: (1.0, 1.0)})


def _initial(P0=None) -> dict:
    P0 = 0.01 * np.eye(3) if P0 is None else P0
    return {1: (np.zeros(3), P0), 2: (np.array([1.0, 0.0, 0.0]), 0.01 * np.eye(3))}


def _uses(method, ev) -> bool:
    if isinstance(ev, LandmarkObservation):
        return method.uses_landmarks
    return method.uses_robots if isinstance(ev, RobotObservation) else True


def _healthy(method) -> None:
    for r in (1, 2):
        x, P = method.estimate(r)
        assert np.isfinite(x).all() and np.isfinite(P).all()
        assert np.linalg.eigvalsh(P).min() >= 0.0, (r, P)


CASES = {
    "time beyond int64 ns": (RobotObservation(1, 2, 1e10, 1.0, 0.0, R), "time"),
    "negative time beyond int64 ns": (LandmarkObservation(1, -1e10, 5, 1.4, 0.8, R), "time"),
    "NaN odometry time": (OdometryInput(1, math.nan, 0.1, 0.0), "time"),
    "inf odometry time": (OdometryInput(1, math.inf, 0.1, 0.0), "time"),
    "time 1e300": (OdometryInput(1, 1e300, 0.1, 0.0), "time"),
    "scalar R": (RobotObservation(1, 2, 0.1, 1.0, 0.0, np.float64(0.01)), "R"),
    "scalar R, landmark": (LandmarkObservation(1, 0.1, 5, 1.4, 0.8, 0.01), "R"),
    "asymmetric R": (
        RobotObservation(1, 2, 0.1, 1.0, 0.0, np.array([[0.01, 1e-3], [0, 0.01]])),
        "R",
    ),
    "3x3 R": (RobotObservation(1, 2, 0.1, 1.0, 0.0, 0.01 * np.eye(3)), "R"),
    "tiny R": (LandmarkObservation(1, 0.1, 5, 1.4, 0.8, 1e-160 * np.eye(2)), "R"),
    "tiny R, robot": (RobotObservation(1, 2, 0.1, 1.0, 0.0, 1e-160 * np.eye(2)), "R"),
    "huge R": (RobotObservation(1, 2, 0.1, 1.0, 0.0, 1e300 * np.eye(2)), "R"),
    "zero range": (RobotObservation(1, 2, 0.1, 0.0, 0.0, R), "range"),
    "negative range": (RobotObservation(1, 2, 0.1, -3.0, 0.0, R), "range"),
    "negative range, landmark": (LandmarkObservation(1, 0.1, 5, -3.0, 0.8, R), "range"),
    "v 1e200": (OdometryInput(1, 0.1, 1e200, 0.0), "speed"),
    "time jump past a day": (OdometryInput(1, 2e5, 0.1, 0.0), "jump"),
    "self observation": (RobotObservation(2, 2, 0.1, 1.0, 0.0, R), "self"),
}


@pytest.mark.parametrize("name", ALL_METHODS)
@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_rejected_with_its_reason(name, case):
    ev, reason = CASES[case]
    m = create(name, _initial(), 0.0, CFG)
    m.process(ev)
    m.process(OdometryInput(1, 0.5, 0.2, 0.0))  # the filter goes on
    kind = {OdometryInput: "odometry", LandmarkObservation: "landmark"}.get(type(ev), "robot")
    counts = m.accounting.counts[kind]
    if not _uses(m, ev):
        assert counts["unused"] == 1
        return
    assert counts["rejected"] == 1 and counts["fused"] == int(kind == "odometry"), counts
    assert m.accounting.rejections()[kind] == {reason: 1}
    _healthy(m)


@pytest.mark.parametrize("name", ALL_METHODS)
@pytest.mark.parametrize("observed", [7, 70000, -1])
def test_an_unknown_robot_id_is_counted_not_raised(name, observed):
    m = create(name, _initial(), 0.0, CFG)
    m.process(RobotObservation(1, observed, 0.1, 1.0, 0.0, R))
    m.process(LandmarkObservation(1, 0.1, 70000, 1.4, 0.8, R))
    m.process(OdometryInput(observed, 0.2, 0.1, 0.0))
    c = m.accounting.counts
    assert c["robot"]["unknown" if m.uses_robots else "unused"] == 1
    assert c["landmark"]["unknown" if m.uses_landmarks else "unused"] == 1
    assert c["odometry"]["unknown"] == 1


STIFF = FilterConfig(noise=ProcessNoise(0.0, 0.0), gate=None)  # no noise to hide rounding
STIFF_P0 = np.diag([1e-6, 1e-6, 1e4])
STIFF_X0 = np.array([0.0, 0.0, 0.3])


def test_the_stiff_prediction_is_really_not_pd():
    x, P, _ = predict(STIFF_X0, STIFF_P0, 100.0, 0.0, 86000.0, True, STIFF.noise)
    assert np.linalg.eigvalsh(P).min() < 0.0 and not pose_ok(x, P)


@pytest.mark.parametrize("name", ALL_METHODS)
def test_a_prediction_that_would_lose_positive_definiteness_is_refused(name):
    """Valid inputs, but a day at 100 m/s with a 1e4 rad² heading variance and no process noise:
    F P Fᵀ rounds to a matrix with a negative eigenvalue. The step is refused ("covariance"),
    nothing of the input is taken, and the belief is kept."""
    initial = {1: (STIFF_X0, STIFF_P0), 2: (np.ones(3), 0.01 * np.eye(3))}
    m = create(name, initial, 0.0, STIFF)
    m.process(OdometryInput(1, 0.0, 100.0, 0.0))
    m.process(OdometryInput(1, 86000.0, 0.0, 0.0))
    assert m.accounting.rejections()["odometry"] == {"covariance": 1}
    x, P = m.estimate(1)
    np.testing.assert_array_equal(P, STIFF_P0)
    assert pose_ok(x, P)


def test_to_ns_refuses_what_the_header_cannot_carry():
    assert to_ns(1.5) == 1_500_000_000
    for t in (1e10, -1e10, math.nan, math.inf):
        with pytest.raises(MessageFormatError, match="int64"):
            to_ns(t)


def test_dcl_counts_undecodable_link_payloads_instead_of_raising():
    class Garbage:
        def __init__(self):
            self.queue = [(0.1, 2, 1, b"\x01\x02junk")]

        def send(self, src, dst, payload, t):
            pass

        def deliver(self, now):
            out, self.queue = self.queue, []
            return out

    node = DCL({1: (np.zeros(3), np.eye(3))}, 0.0, CFG, link=Garbage(), local={1})
    node.process(OdometryInput(1, 0.2, 0.1, 0.0))
    assert node.comm_stats()["ignored"] == 1


def test_one_deployed_table_for_the_runner_and_the_registry():
    from dcl_hil.experiment import evaluate

    assert evaluate.DEPLOYED is DEPLOYED
    assert DEPLOYED == {"CCL": "CCL-DEPLOYED", "CCL-LM": "CCL-LM-DEPLOYED"}


@pytest.mark.parametrize("name", ALL_METHODS)
@pytest.mark.parametrize("t", [math.nan, math.inf, -math.inf, 1e300, 2e5])
def test_an_estimate_at_a_time_no_event_may_carry_is_refused_and_changes_nothing(name, t):
    """Predicted to 1e300 s the belief was inf/NaN; now a ValueError naming the time, like the
    events refused for "time" and "jump", and the next estimate is the one before."""
    m = create(name, _initial(), 0.0, CFG)
    m.process(OdometryInput(1, 0.5, 0.2, 0.0))
    before = m.estimate(1, 1.0)
    with pytest.raises(ValueError, match="estimate at t ="):
        m.estimate(1, t)
    after = m.estimate(1, 1.0)
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    _healthy(m)
