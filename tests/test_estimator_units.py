"""Models, EKF primitives, messages, registry, input validation and the lossy-link protocol."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.estimator import METHODS, create, method_class
from dcl_hil.estimator.errors import MessageFormatError, UnknownMethodError
from dcl_hil.estimator.events import (
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.link import DirectLink
from dcl_hil.estimator.messages import (
    BeliefSnapshot,
    DetectionUpload,
    JointReply,
    ObservationNotice,
    OdometryUpload,
    StateBroadcast,
    decode,
)
from dcl_hil.estimator.models import ProcessNoise, motion, relative_model, wrap, wrap_array
from tests.estimator_sim import simulate

R = np.diag([0.05**2, 0.02**2])


def numeric_jacobian(f, x, eps=1e-7):
    f0 = f(x)
    J = np.zeros((len(f0), len(x)))
    for k in range(len(x)):
        d = np.zeros(len(x))
        d[k] = eps
        diff = f(x + d) - f(x - d)
        diff[-1 if len(f0) == 2 else 2] = wrap(diff[-1 if len(f0) == 2 else 2])
        J[:, k] = diff / (2 * eps)
    return J


@pytest.mark.parametrize("midpoint", [True, False])
def test_motion_jacobians_match_finite_differences(midpoint):
    x, u, dt = np.array([0.3, -1.2, 2.9]), np.array([0.4, 0.7]), 0.2
    _, F, G = motion(x, *u, dt, midpoint)
    np.testing.assert_allclose(
        F, numeric_jacobian(lambda s: motion(s, *u, dt, midpoint)[0], x), atol=1e-7
    )
    Gn = numeric_jacobian(lambda v: motion(x, v[0], v[1], dt, midpoint)[0], u)
    np.testing.assert_allclose(G, Gn, atol=1e-7)


def test_relative_model_jacobians_and_wrap():
    x1, x2 = np.array([1.0, 2.0, 3.1]), np.array([-1.0, 2.5, 0.2])
    z, H1, H2 = relative_model(x1, x2)
    assert -np.pi < z[1] <= np.pi
    np.testing.assert_allclose(
        H1, numeric_jacobian(lambda s: relative_model(s, x2)[0], x1), atol=1e-6
    )
    np.testing.assert_allclose(
        H2, numeric_jacobian(lambda s: relative_model(x1, s)[0], x2), atol=1e-6
    )
    assert relative_model(x1, x1) is None
    assert wrap(np.pi) == pytest.approx(np.pi) and wrap(-np.pi) == pytest.approx(np.pi)
    np.testing.assert_allclose(wrap_array([3 * np.pi, -3 * np.pi + 0.1]), [np.pi, -np.pi + 0.1])


def test_partial_steps_add_the_same_variance():
    noise = ProcessNoise.per_sample(0.1, 0.1, 1 / 6)
    cfg = FilterConfig(noise=noise, input_mode="hold")
    whole = create("DR", {1: (np.zeros(3), 1e-4 * np.eye(3))}, 0.0, cfg)
    whole.process(OdometryInput(1, 0.0, 0.0, 0.0))
    _, P_whole = whole.estimate(1, 1.0)
    cut = create("DR", {1: (np.zeros(3), 1e-4 * np.eye(3))}, 0.0, cfg)
    for k in range(7):  # uneven cuts, same zero input: variance grows linearly in time
        cut.process(OdometryInput(1, [0.0, 0.1, 0.15, 0.4, 0.41, 0.7, 0.95][k], 0.0, 1e-15 * k))
    np.testing.assert_allclose(cut.estimate(1, 1.0)[1][2, 2], P_whole[2, 2], rtol=1e-9)


def test_messages_round_trip_and_refuse_bad_bytes():
    msgs = [
        ObservationNotice(1, 2, 7, 123456789),
        BeliefSnapshot(
            2, 1, 7, 123456789, x=(1.0, 2.0, 3.0), P=tuple(range(6)), sigma=tuple(range(9))
        ),
        JointReply(1, 2, 7, 123456789, x=(1.0, 2.0, 3.0), P=tuple(range(6)), flags=0),
        StateBroadcast(1, 0xFFFF, 8, 5, x=(1.0, 2.0, 3.0), P=tuple(float(v) for v in range(9))),
        OdometryUpload(3, 0xFFFE, 9, 10, v=0.1, w=-0.2),
        DetectionUpload(
            3, 0xFFFE, 10, 11, kind=1, target=4, range=2.0, bearing=0.1, R=(1.0, 0.0, 2.0)
        ),
    ]
    sizes = [18, 18 + 1 + 144, 18 + 1 + 72, 18 + 96, 18 + 16, 18 + 3 + 40]
    for msg, size in zip(msgs, sizes, strict=True):
        data = msg.to_bytes()
        assert len(data) == size == type(msg).size()
        assert data[0] == 1
        back = decode(data)
        assert type(back) is type(msg) and back.to_bytes() == data
        assert tuple(np.ravel(getattr(back, "x", ()))) == tuple(np.ravel(getattr(msg, "x", ())))
    data = msgs[1].to_bytes()
    with pytest.raises(MessageFormatError, match="bytes"):
        BeliefSnapshot.from_bytes(data[:-1])
    with pytest.raises(MessageFormatError, match="version"):
        decode(b"\x02" + data[1:])
    with pytest.raises(MessageFormatError, match="type"):
        JointReply.from_bytes(b"\x01\x02" + data[2:91])
    with pytest.raises(MessageFormatError, match="unknown type"):
        decode(b"\x01\x63" + data[2:])


def test_registry_names_and_unknown_name():
    assert list(METHODS) == ["DR", "SL", "CCL", "DCL", "CCL-LM", "DCL-LM", "NAIVE"]
    assert method_class("dcl-lm").name == "DCL-LM"
    with pytest.raises(UnknownMethodError, match=r"choose from .*'DCL'"):
        method_class("EKF")


def test_bad_inputs_are_rejected_and_counted():
    cfg = FilterConfig(landmarks={5: (1.0, 1.0)})
    init = {1: (np.zeros(3), 0.01 * np.eye(3)), 2: (np.ones(3), 0.01 * np.eye(3))}
    for name in METHODS:
        m = create(name, init, 0.0, cfg)
        m.process(OdometryInput(1, 0.1, float("nan"), 0.0))
        m.process(OdometryInput(9, 0.1, 0.1, 0.0))
        m.process(LandmarkObservation(1, 0.2, 5, float("inf"), 0.0, R))
        m.process(LandmarkObservation(1, 0.2, 6, 1.0, 0.0, R))
        m.process(RobotObservation(1, 2, 0.3, 1.0, 0.0, -R))
        m.process(RobotObservation(1, 1, 0.3, 1.0, 0.0, R))
        m.process(OdometryInput(1, 0.5, 0.1, 0.0))
        m.process(LandmarkObservation(1, 0.4, 5, 1.4, 0.7, R))  # older than robot 1's filter time
        c = m.accounting.counts
        assert c["odometry"]["rejected"] == 1 and c["odometry"]["unknown"] == 1
        assert sum(c["odometry"].values()) - c["odometry"]["received"] == 3
        for kind in ("landmark", "robot"):
            assert sum(c[kind].values()) == 2 * c[kind]["received"], (name, kind, c[kind])
        x, P = m.estimate(1)
        assert np.all(np.isfinite(x)) and np.all(np.linalg.eigvalsh(P) > 0)


def _sim():
    cfg = FilterConfig(noise=ProcessNoise(0.02**2, 0.05**2), gate=None, input_mode="interval",
                       landmarks={10: (0.0, 5.0)})  # fmt: skip
    schedule = {0: [(1, 2)], 3: [(2, 3)]}
    sim = simulate(np.random.default_rng(7), 3, 120, 0.125, cfg,
                   lambda k: schedule.get(k % 6, []), landmark_robots=(1,))  # fmt: skip
    return cfg, sim


def test_latency_is_replayed_to_the_instant_exchange_result():
    cfg, sim = _sim()
    instant = create("DCL-LM", sim.initial, 0.0, cfg)
    delayed = create("DCL-LM", sim.initial, 0.0, cfg, link=DirectLink(latency=0.05))
    for ev in sim.events:
        instant.process(ev)
        delayed.process(ev)
    delayed.flush(sim.events[-1].t + 0.5)
    assert (
        delayed.accounting.counts["robot"]["fused"] == instant.accounting.counts["robot"]["fused"]
    )
    for r in (1, 2, 3):
        np.testing.assert_allclose(delayed.estimate(r)[0], instant.estimate(r)[0], atol=1e-9)
        np.testing.assert_allclose(delayed.estimate(r)[1], instant.estimate(r)[1], atol=1e-9)


def test_lost_replies_time_out_and_next_exchange_uses_ci():
    cfg, sim = _sim()
    drop_replies = lambda src, dst, payload, t: payload[1] == JointReply.TYPE and t < 5.0  # noqa: E731
    m = create(
        "DCL-LM", sim.initial, 0.0, cfg, link=DirectLink(drop=drop_replies), reply_timeout=0.3
    )
    for ev in sim.events:
        m.process(ev)
    stats = m.comm_stats()
    assert stats["timeouts"] > 0 and stats["ci"] > 0
    for a, b in [(1, 2), (2, 3)]:
        Pab = m.cross_covariance(a, b)
        joint = np.block([[m.estimate(a)[1], Pab], [Pab.T, m.estimate(b)[1]]])
        assert np.all(np.linalg.eigvalsh(joint) > 0)
