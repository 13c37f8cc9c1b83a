"""Initial-frame bootstrap: robot 2's odometry frame at any heading in [−π, π) and any position,
recovered from mutual range–bearing fixes plus both robots' odometry (estimator/frames.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from dcl_hil.estimator.frames import (
    BootstrapConfig,
    FrameBootstrap,
    MutualObservation,
    solve_transform,
)
from dcl_hil.estimator.sync import OdometryBuffer, integrate_arc
from dcl_hil.samples import Odometry

R_PAPER = np.diag([0.02**2, math.radians(2.0) ** 2])  # σ_d = 2 cm, σ_φ = 2° (paper §IV-A)


def compose(a, b):
    """a ∘ b for SE(2) poses (x, y, θ)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def inverse(a):
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]])


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def world_tracks(n=30, rate=10.0, v2=0.2, w2=-0.3):
    """Robot 1 from the origin on an arc, robot 2 ahead of it on another arc (world = O1)."""
    ts = np.arange(n) / rate
    p1 = [integrate_arc(np.zeros(3), 0.15, 0.2, t) for t in ts]
    start2 = np.array([1.8, 0.6, 2.0])
    p2 = [integrate_arc(start2, v2, w2, t) for t in ts]
    return ts, p1, p2


def observe(ts, p1, p2, T, rng, R=R_PAPER):
    """Fixes of robot 2 by robot 1, with robot 2's odometry expressed in O2 = T⁻¹(world)."""
    out = []
    for t, a, w in zip(ts, p1, p2, strict=True):
        d = w[:2] - a[:2]
        z = np.array([math.hypot(*d), wrap(math.atan2(d[1], d[0]) - a[2])])
        z = z + rng.multivariate_normal(np.zeros(2), R)
        out.append(MutualObservation(t, z, R, a, compose(inverse(T), w)))
    return out


def pose_error(est, truth_world, obs_last):
    pose, cov = est.apply(obs_last.pose2)
    e = pose - truth_world
    e[2] = wrap(e[2])
    return e, cov


@pytest.mark.parametrize("seed", range(6))
def test_any_heading_offset_gives_exactly_the_aligned_case_accuracy(seed):
    rng = np.random.default_rng(seed)
    ts, p1, p2 = world_tracks()
    T = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi)])
    noise_seed = int(rng.integers(1 << 30))
    aligned = observe(ts, p1, p2, np.zeros(3), np.random.default_rng(noise_seed))
    rotated = observe(ts, p1, p2, T, np.random.default_rng(noise_seed))
    est0, est = solve_transform(aligned), solve_transform(rotated)
    assert est0.ready and est.ready, (est0.reason, est.reason)
    # the method is equivariant: T̂ = T̂_aligned ∘ T, so errors in the map frame are identical
    assert abs(wrap(est.transform[2] - T[2]) - wrap(est0.transform[2])) < 1e-9
    e0, _ = pose_error(est0, p2[-1], aligned[-1])
    e, _ = pose_error(est, p2[-1], rotated[-1])
    assert np.allclose(e, e0, atol=1e-8)
    assert abs(e[2]) < math.radians(8) and math.hypot(*e[:2]) < 0.1


def test_monte_carlo_random_frames_are_accurate_and_consistent():
    """40 runs, ψ uniform in [−π, π): robot 2's pose NEES inside the 95 % χ² band of 3 dof."""
    rng = np.random.default_rng(100)
    ts, p1, p2 = world_tracks()
    m = 40
    nees, head = [], []
    for _ in range(m):
        T = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi)])
        obs = observe(ts, p1, p2, T, rng)
        est = solve_transform(obs)
        assert est.ready
        e, cov = pose_error(est, p2[-1], obs[-1])
        nees.append(e @ np.linalg.solve(cov, e))
        head.append(wrap(est.transform[2] - T[2]))
    lo, hi = chi2.ppf([0.025, 0.975], 3 * m) / m
    assert lo <= np.mean(nees) <= hi, np.mean(nees)
    rms_heading = math.sqrt(np.mean(np.square(head)))
    predicted = math.sqrt(solve_transform(observe(ts, p1, p2, np.zeros(3), rng)).cov[2, 2])
    assert 0.6 <= rms_heading / predicted <= 1.5
    assert math.degrees(rms_heading) < 5.0


def test_noisy_odometry_with_its_covariance_is_not_overconfident():
    """Both robots dead-reckon with input noise; the DR covariances go into each fix."""
    rng = np.random.default_rng(7)
    sig_v, sig_w, dt, steps = 0.02, 0.02, 0.1, 30
    nees = []
    for _ in range(30):
        T = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)])
        true1, true2 = np.zeros(3), np.array([1.8, 0.6, 2.0])
        dr1, dr2 = np.zeros(3), compose(inverse(T), true2)
        cov1, cov2 = np.zeros((3, 3)), np.zeros((3, 3))
        obs = []
        for k in range(steps):
            if k:
                for u, true, who in (((0.15, 0.2), true1, 1), ((0.2, -0.3), true2, 2)):
                    noisy = (u[0] + rng.normal(0, sig_v), u[1] + rng.normal(0, sig_w))
                    new_true = integrate_arc(true, *u, dt)
                    dr = dr1 if who == 1 else dr2
                    th = dr[2] + 0.5 * noisy[1] * dt
                    F = np.array(
                        [
                            [1, 0, -noisy[0] * dt * math.sin(th)],
                            [0, 1, noisy[0] * dt * math.cos(th)],
                            [0, 0, 1],
                        ]
                    )
                    G = np.array([[dt * math.cos(th), 0], [dt * math.sin(th), 0], [0, dt]])
                    Q = G @ np.diag([sig_v**2, sig_w**2]) @ G.T
                    new_dr = integrate_arc(dr, *noisy, dt)
                    if who == 1:
                        true1, dr1, cov1 = new_true, new_dr, F @ cov1 @ F.T + Q
                    else:
                        true2, dr2, cov2 = new_true, new_dr, F @ cov2 @ F.T + Q
            d = true2[:2] - true1[:2]
            z = np.array([math.hypot(*d), wrap(math.atan2(d[1], d[0]) - true1[2])])
            z = z + rng.multivariate_normal(np.zeros(2), R_PAPER)
            obs.append(MutualObservation(k * dt, z, R_PAPER, dr1.copy(), dr2.copy(), cov1, cov2))
        est = solve_transform(obs)
        e = est.transform - T
        e[2] = wrap(e[2])
        nees.append(e @ np.linalg.solve(est.cov, e))
    # random-walk DR model (heading-to-position coupling between fixes neglected): measured 3.65
    # for 3 expected; treating the fixes' DR errors as independent gave 9.7
    assert 2.0 < np.mean(nees) < 4.5, np.mean(nees)


def test_not_ready_without_robot_2_translating():
    ts, p1, _ = world_tracks()
    parked = [np.array([1.8, 0.6, 2.0])] * len(ts)  # robot 1 drives, robot 2 stands still
    obs = observe(ts, p1, parked, np.array([1.0, 2.0, 0.5]), np.random.default_rng(1))
    est = solve_transform(obs)
    assert not est.ready and "spread" in est.reason and "heading std" in est.reason
    one = solve_transform(obs[:1])
    assert not one.ready and "observation" in one.reason


def test_gross_outlier_is_rejected():
    ts, p1, p2 = world_tracks()
    T = np.array([2.0, -1.0, -2.5])
    obs = observe(ts, p1, p2, T, np.random.default_rng(2))
    bad = obs[10]
    obs[10] = MutualObservation(bad.t, bad.z + np.array([0.8, 0.3]), bad.R, bad.pose1, bad.pose2)
    est = solve_transform(obs)
    assert est.ready and est.n_rejected == 1 and est.n_used == len(obs) - 1
    assert abs(wrap(est.transform[2] - T[2])) < math.radians(5)


def test_cylinder_offset_on_robot_2_is_modelled():
    ts, p1, p2 = world_tracks()
    c2 = np.array([0.1, 0.0])  # post 10 cm ahead of robot 2's base_link
    posts = [compose(w, np.array([*c2, 0.0])) for w in p2]
    T = np.array([0.5, 0.5, 1.0])
    obs = [
        MutualObservation(o.t, o.z, o.R, o.pose1, compose(inverse(T), w))
        for o, w in zip(observe(ts, p1, posts, T, np.random.default_rng(3)), p2, strict=True)
    ]
    good = solve_transform(obs, BootstrapConfig(offset2=(0.1, 0.0)))
    naive = solve_transform(obs)
    err = lambda est: math.hypot(*(est.transform[:2] - T[:2]))  # noqa: E731
    assert err(good) < 0.05 < err(naive)


def test_bootstrap_reads_poses_from_odometry_buffers():
    ts, p1, p2 = world_tracks(n=40)
    T = np.array([-1.0, 3.0, 3.0])
    odom1, odom2 = OdometryBuffer(), OdometryBuffer()
    for k in range(0, 26):  # 6 Hz encoder samples covering the fixes
        t = k / 6
        a = integrate_arc(np.zeros(3), 0.15, 0.2, t)
        b = compose(inverse(T), integrate_arc(np.array([1.8, 0.6, 2.0]), 0.2, -0.3, t))
        odom1.add(Odometry(t=t, dt=1 / 6, v=0.15, w=0.2, x=a[0], y=a[1], theta=a[2]))
        odom2.add(Odometry(t=t, dt=1 / 6, v=0.2, w=-0.3, x=b[0], y=b[1], theta=b[2]))
    boot = FrameBootstrap()
    rng = np.random.default_rng(4)
    for o in observe(ts, p1, p2, T, rng):
        boot.add_detection(o.t, o.z, o.R, odom1, odom2)
    est = boot.estimate()
    assert est.ready and abs(wrap(est.transform[2] - T[2])) < math.radians(5)
    assert np.allclose(est.transform[:2], T[:2], atol=0.1)


PAPER_LIMITS = BootstrapConfig(
    min_observations=5, max_heading_std=math.radians(15.0), max_position_std=0.5
)  # the readiness of `node_config.bootstrap_config`: a few fixes, loose σ limits


def few_fixes(seed, count):
    """`count` fixes spread over 4 s of `world_tracks`, in a random frame (returned with T)."""
    rng = np.random.default_rng(seed)
    ts, p1, p2 = world_tracks(n=41)
    T = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi)])
    picks = np.linspace(0, 40, count).astype(int)
    keep = set(picks.tolist())
    fixes = [(t, a, b) for k, (t, a, b) in enumerate(zip(ts, p1, p2, strict=True)) if k in keep]
    return observe(*zip(*fixes, strict=True), T, rng), T


def misassociated(o, shift=(0.0, 0.6)):
    """The fix as a wrong association makes it: another object `shift` (robot 1's frame) away."""
    d = o.z[0] * np.array([math.cos(o.z[1]), math.sin(o.z[1])]) + np.asarray(shift)
    z = np.array([math.hypot(*d), math.atan2(d[1], d[0])])
    return MutualObservation(o.t, z, o.R, o.pose1, o.pose2, o.cov1, o.cov2)


def transform_nees(est, T):
    e = est.transform - T
    e[2] = wrap(e[2])
    return float(e @ np.linalg.solve(est.cov, e))


def test_static_robot_2_in_view_is_refused_with_the_paper_limits():
    """Robot 1 circles a parked robot 2: however many fixes, ψ is unobservable (no spread)."""
    ts, p1, _ = world_tracks(n=60)
    parked = [np.array([1.8, 0.6, 2.0])] * len(ts)
    obs = observe(ts, p1, parked, np.array([1.0, 2.0, 0.5]), np.random.default_rng(5))
    est = solve_transform(obs, PAPER_LIMITS)
    assert not est.ready and "spread" in est.reason and est.spread < 1e-9


def test_one_wrong_association_among_few_fixes_is_dropped_not_fused():
    """Six fixes, one of another object 0.6 m from robot 2: its pull on a five-fix fit can push
    the others past the per-fix gate, and the old fallback then kept them all (ready, transform
    NEES 34–66). Now the set fails the χ² test and the one fix that explains it is dropped: the
    wrong fix is never used, and what is accepted is within its covariance."""
    ready = 0
    for seed in range(20):
        obs, T = few_fixes(seed, 6)
        obs[2] = misassociated(obs[2])
        est = solve_transform(obs, PAPER_LIMITS)
        assert 2 not in est.used and not est.inconsistent, (seed, est.used, est.reason)
        if est.ready:
            ready += 1
            assert transform_nees(est, T) < chi2.ppf(0.999, 3), seed
    assert ready >= 12  # measured 15: the gate may also drop a good fix, leaving too few


def test_fixes_no_single_transform_explains_are_refused():
    """Five fixes, two of them of another object: no one fix explains the misfit, so no transform
    is accepted (the old fallback kept all five once fewer than two passed the gate)."""
    refused = 0
    for seed in range(20):
        obs, T = few_fixes(seed, 5)
        obs[1], obs[3] = misassociated(obs[1], (0.0, 0.6)), misassociated(obs[3], (0.5, -0.4))
        est = solve_transform(obs, PAPER_LIMITS)
        if est.ready:
            assert transform_nees(est, T) < chi2.ppf(0.999, 3), (seed, est.used)
        else:
            refused += 1
    assert refused >= 15


def test_well_conditioned_few_fixes_align_within_their_covariance():
    """Consistent five-fix sets pass the χ² test (refused at its 1 % level, up to a few more
    for the σ limits) and the transform errors are what their covariance says: the tail beyond
    the χ²₃ 99 % quantile stays small and the mean NEES near 3 (measured 3.35 over 200 sets:
    five fixes leave the linearized covariance about 10 % optimistic)."""
    nees = []
    for seed in range(60):
        obs, T = few_fixes(1000 + seed, 5)
        est = solve_transform(obs, PAPER_LIMITS)
        if est.ready:
            nees.append(transform_nees(est, T))
    assert len(nees) >= 56
    assert np.mean(np.array(nees) > chi2.ppf(0.99, 3)) <= 0.05
    assert 2.0 <= np.mean(nees) <= 4.0, np.mean(nees)
