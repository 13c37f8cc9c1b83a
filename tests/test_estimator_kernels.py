"""The closed-form kernels the filters run equal the matrix equations they stand for."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dcl_hil.estimator import create
from dcl_hil.estimator.dcl import Agent
from dcl_hil.estimator.deployed_ccl import upload
from dcl_hil.estimator.ekf import ekf_update, inv_sym2, joseph, nis2, symmetrize
from dcl_hil.estimator.events import (
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.messages import CENTRE, DetectionUpload, OdometryUpload
from dcl_hil.estimator.models import ProcessNoise, motion, predict, process_cov

RNG_SEED = 7


def _spd(rng, n: int, scale: float = 1.0) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return symmetrize(scale * (A @ A.T + 0.05 * np.eye(n)))


def _reference_update(x, P, H, r, R):
    """The textbook form: S = sym(H P Hᵀ + R), K = P Hᵀ S⁻¹ by a solve, Joseph covariance."""
    S = symmetrize(H @ P @ H.T + R)
    K = np.linalg.solve(S, (P @ H.T).T).T
    return x + K @ r, joseph(P, K, H, R), float(r @ np.linalg.solve(S, r))


@pytest.mark.parametrize("midpoint", [True, False])
def test_predict_equals_motion_and_process_cov(midpoint):
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(300):
        x, P = rng.normal(size=3) * 5, _spd(rng, 3, rng.uniform(1e-4, 1.0))
        v, w, dt = rng.normal(), rng.normal(), rng.uniform(1e-3, 0.5)
        noise = ProcessNoise(rng.uniform(1e-4, 0.1), rng.uniform(1e-4, 0.1), rng.uniform(0, 1e-2),
                             *rng.uniform(0, 1e-2, 4) * (rng.random() < 0.5))  # fmt: skip
        x_ref, F_ref, G = motion(x, v, w, dt, midpoint)
        P_ref = symmetrize(F_ref @ P @ F_ref.T + process_cov(G, dt, noise, v, w))
        x_new, P_new, F = predict(x, P, v, w, dt, midpoint, noise)
        np.testing.assert_array_equal(x_new, x_ref)
        np.testing.assert_array_equal(F, F_ref)
        np.testing.assert_allclose(P_new, P_ref, rtol=1e-13, atol=1e-15 * np.abs(P_ref).max())
        np.testing.assert_array_equal(P_new, P_new.T)
        assert predict(x, P, v, w, dt, midpoint, noise, jacobian=False)[2] is None


def test_pose_update_equals_the_matrix_form_and_gates_alike():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(300):
        x, P, R = rng.normal(size=3), _spd(rng, 3, rng.uniform(1e-3, 1.0)), _spd(rng, 2, 0.01)
        H, r = rng.normal(size=(2, 3)), rng.normal(size=2) * 0.3
        x_ref, P_ref, d2_ref = _reference_update(x, P, H, r, R)
        x_new, P_new, d2 = ekf_update(x, P, H, r, R, None)
        np.testing.assert_allclose(x_new, x_ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(P_new, P_ref, rtol=1e-10, atol=1e-13 * np.abs(P).max())
        np.testing.assert_array_equal(P_new, P_new.T)
        assert d2 == pytest.approx(d2_ref, rel=1e-12)
        gated = ekf_update(x, P, H, r, R, 0.5 * d2)
        assert gated[:2] == (None, None) and gated[2] == d2
        assert ekf_update(x, P, H, r, R, 2.0 * d2)[0] is not None


def test_joint_update_and_2x2_inverse_equal_numpy():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(100):
        S = _spd(rng, 2) + np.array([[0.0, 1e-9], [0.0, 0.0]])  # slightly asymmetric
        np.testing.assert_allclose(inv_sym2(S), np.linalg.inv(symmetrize(S)), rtol=1e-12)
        r = rng.normal(size=2)
        assert nis2(r, inv_sym2(S)) == pytest.approx(r @ np.linalg.solve(symmetrize(S), r))
        x, P, R = rng.normal(size=6), _spd(rng, 6), _spd(rng, 2, 0.01)
        H = rng.normal(size=(2, 6))
        x_ref, P_ref, d2_ref = _reference_update(x, P, H, r, R)
        x_new, P_new, d2 = ekf_update(x, P, H, r, R, None)  # the 6-state (NAIVE) matrix path
        np.testing.assert_allclose(P_new, P_ref, rtol=1e-10, atol=1e-13 * np.abs(P).max())
        np.testing.assert_allclose(x_new, x_ref, rtol=1e-12, atol=1e-14)
        assert d2 == pytest.approx(d2_ref, rel=1e-12)


def test_factor_scaling_is_the_linear_solve_and_refuses_a_singular_prior():
    rng = np.random.default_rng(RNG_SEED)
    agent = Agent(1, np.zeros(3), _spd(rng, 3), 0.0, FilterConfig())
    sigma2, sigma3 = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    agent.sigma[2], agent.sigma[3] = sigma2, sigma3
    P_prior, agent.P = agent.P, _spd(rng, 3)
    agent.scale_factors(P_prior, exclude=(3,))
    Lam = np.linalg.solve(P_prior, agent.P).T
    np.testing.assert_array_equal(agent.sigma.get(2), Lam @ sigma2)
    np.testing.assert_array_equal(agent.sigma.get(3), sigma3)
    with pytest.raises(np.linalg.LinAlgError):
        agent.scale_factors(np.zeros((3, 3)))


def test_ccl_counts_upload_bytes_of_the_encoded_messages():
    R = np.diag([0.05**2, 0.02**2])
    events = [
        OdometryInput(1, 0.1, 0.2, 0.01),
        OdometryInput(2, 0.1, 0.1, 0.0),
        LandmarkObservation(1, 0.15, 7, 3.0, 0.2, R),
        RobotObservation(1, 2, 0.2, 2.0, -0.1, R),
    ]
    cfg = FilterConfig(landmarks={7: (3.0, 0.5)})
    initial = {1: (np.zeros(3), 0.01 * np.eye(3)), 2: (np.array([2.0, 0.0, 0.0]), np.eye(3) / 100)}
    ccl = create("CCL-LM", initial, 0.0, cfg)
    for ev in events:
        ccl.process(ev)
    encoded = [upload(ev, k, CENTRE).to_bytes() for k, ev in enumerate(events)]
    assert ccl.comm_stats() == {"upload_messages": 4, "upload_bytes": sum(map(len, encoded))}
    for ev in events[2:]:  # from_event(dst=) is the message with its destination replaced
        message = DetectionUpload.from_event(ev, 5, dst=3)
        assert message == dataclasses.replace(DetectionUpload.from_event(ev, 5), dst=3)
        assert len(message.to_bytes()) == DetectionUpload.size()
    assert len(upload(events[0], 1, 0).to_bytes()) == OdometryUpload.size()


def test_motion_dependent_noise_is_variance_per_metre_and_per_radian():
    """q(V, ω) = q + a·|V| + b·|ω|: at rest only the constant density; driving d metres and
    turning φ radians adds a·d and b·φ to the input variance, however the span is cut."""
    noise = ProcessNoise(1e-4, 4e-4, 0.0, q_v_per_v=2e-3, q_w_per_w=5e-3)
    assert noise.densities(0.0, 0.0) == (1e-4, 4e-4)
    for steps in (1, 7):
        dt = 2.0 / steps
        x, P = np.zeros(3), np.zeros((3, 3))
        for _ in range(steps):
            x, P, _ = predict(x, P, 0.0, -0.3, dt, True, noise)  # turning on the spot
        assert P[2, 2] == pytest.approx(4e-4 * 2.0 + 5e-3 * 0.6, rel=1e-12)
    x, P, _ = predict(np.zeros(3), np.zeros((3, 3)), 0.5, 0.0, 2.0, True, noise)
    assert P[0, 0] == pytest.approx((1e-4 + 2e-3 * 0.5) * 2.0, rel=1e-12)  # G_V = Δt along x
