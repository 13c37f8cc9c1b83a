"""Exactness tests T1–T5 of estimation.md §3.3: DCL against CCL and the Schmidt-CCL oracle."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.estimator import create
from dcl_hil.estimator.ekf import is_pd
from dcl_hil.estimator.events import FilterConfig, LandmarkObservation, OdometryInput
from dcl_hil.estimator.models import ProcessNoise, motion, process_cov
from dcl_hil.eval.metrics import anees_bounds, errors, nees
from dcl_hil.eval.replay import replay
from tests.estimator_sim import simulate

# Times on a binary-exact 1/8 s grid, so the integer-ns times carried by DCL messages are the
# event times exactly (at 1/6 s they differ by < 1 ns, which would show at ~1e-10).
DT = 0.125
LANDMARKS = {10: (0.0, 5.0), 11: (8.0, -2.0), 12: (4.0, 6.0)}


def config(**kw) -> FilterConfig:
    base = dict(
        noise=ProcessNoise(0.02**2, 0.05**2),
        gate=None,  # no decision may flip between the filters compared (T1 recipe)
        input_mode="interval",
        landmarks=LANDMARKS,
    )
    base.update(kw)
    return FilterConfig(**base)


def run_all(names, sim, cfg, **options):
    out = {}
    for name in names:
        m = create(name, sim.initial, 0.0, cfg, **options.get(name, {}))
        for ev in sim.events:
            m.process(ev)
        out[name] = m
    return out


def max_diff(a, b, robots):
    d = 0.0
    for r in robots:
        xa, Pa = a.estimate(r)
        xb, Pb = b.estimate(r)
        d = max(d, np.abs(xa - xb).max(), np.abs(Pa - Pb).max())
    return d


def every(n, pairs):
    return lambda k: pairs if k % n == 0 else []


# -- T1 ----------------------------------------------------------------------------------------
def test_t1_two_robots_relative_only_dcl_equals_ccl():
    rng = np.random.default_rng(1)
    cfg = config()
    sim = simulate(rng, 2, 240, DT, cfg, every(2, [(1, 2)]))
    m = run_all(["CCL", "DCL"], sim, cfg)
    assert m["DCL"].accounting.counts["robot"]["fused"] == 120
    assert max_diff(m["CCL"], m["DCL"], (1, 2)) < 1e-9
    np.testing.assert_allclose(
        m["DCL"].cross_covariance(1, 2), m["CCL"].covariance(1, 2), rtol=0, atol=1e-9
    )
    # the run is informative: the relative updates moved the filters away from dead reckoning
    dr = run_all(["DR"], sim, cfg)["DR"]
    assert max_diff(m["CCL"], dr, (1, 2)) > 1e-2


def test_t1_also_holds_with_the_reverse_direction_and_6hz_times():
    rng = np.random.default_rng(2)
    cfg = config()
    sim = simulate(
        rng, 2, 200, 1 / 6, cfg, lambda k: [(1, 2)] if k % 4 == 0 else [(2, 1)] * (k % 4 == 2)
    )
    m = run_all(["CCL", "DCL"], sim, cfg)
    assert max_diff(m["CCL"], m["DCL"], (1, 2)) < 1e-9
    np.testing.assert_allclose(
        m["DCL"].cross_covariance(1, 2), m["CCL"].covariance(1, 2), rtol=0, atol=1e-9
    )


class TypoCCL:
    """Two-robot joint filter with the paper's printed eq. 3, P12⁺ = F1 P12ᵀ F2ᵀ (the typo)."""

    def __init__(self, ccl):
        self.ccl = ccl  # reuse the correct filter's update; only prediction differs

    def process(self, ev):
        c = self.ccl
        if isinstance(ev, OdometryInput):
            s = c._s(ev.robot)
            o = c._s(3 - ev.robot)
            clock = c.clocks[ev.robot]
            dt = ev.t - clock.t
            x_new, F, G = motion(c.X[s], ev.v, ev.w, dt, c.config.midpoint)
            c.X[s] = x_new
            c.P[s, s] = F @ c.P[s, s] @ F.T + process_cov(G, dt, c.config.noise)
            P12 = c.P[s, o]
            c.P[s, o] = F @ P12.T  # the typo: transpose before the own Jacobian
            c.P[o, s] = c.P[s, o].T
            clock.t, clock.v, clock.w = ev.t, ev.v, ev.w
        else:
            c.process(ev)


def test_t1_nonsymmetric_prior_p12_catches_the_eq3_typo():
    rng = np.random.default_rng(3)
    cfg = config()
    sim = simulate(rng, 2, 160, DT, cfg, every(2, [(1, 2)]))
    P12 = np.array(
        [[1.0e-3, 4.0e-4, -2.0e-4], [-3.0e-4, 6.0e-4, 1.0e-4], [2.0e-4, -1.0e-4, 2.0e-4]]
    )
    assert np.abs(P12 - P12.T).max() > 1e-4
    options = {n: {"cross0": {(1, 2): P12}} for n in ("CCL", "DCL")}
    m = run_all(["CCL", "DCL"], sim, cfg, **options)
    assert max_diff(m["CCL"], m["DCL"], (1, 2)) < 1e-9
    typo = TypoCCL(create("CCL", sim.initial, 0.0, cfg, cross0={(1, 2): P12}))
    for ev in sim.events:
        typo.process(ev)
    # the typo is visible far above the 1e-9 equality tolerance
    assert max_diff(typo.ccl, m["DCL"], (1, 2)) > 1e-5


# -- T2 ----------------------------------------------------------------------------------------
def test_t2_dcl_lm_equals_schmidt_and_is_less_certain_than_ccl_lm():
    rng = np.random.default_rng(4)
    cfg = config()
    sim = simulate(rng, 2, 240, DT, cfg, every(4, [(1, 2)]), landmark_robots=(1,))
    m = run_all(
        ["DCL-LM", "SCHMIDT-CCL", "CCL-LM"], sim, cfg, **{"SCHMIDT-CCL": {"use_landmarks": True}}
    )
    assert m["DCL-LM"].accounting.counts["landmark"]["fused"] > 100
    assert max_diff(m["DCL-LM"], m["SCHMIDT-CCL"], (1, 2)) < 1e-9
    np.testing.assert_allclose(
        m["DCL-LM"].cross_covariance(1, 2), m["SCHMIDT-CCL"].covariance(1, 2), atol=1e-9, rtol=0
    )
    # by design DCL-LM does not pass robot 1's landmark corrections on to robot 2
    assert max_diff(m["DCL-LM"], m["CCL-LM"], (1, 2)) > 1e-4
    assert np.trace(m["CCL-LM"].estimate(2)[1]) < np.trace(m["DCL-LM"].estimate(2)[1])


# -- T3 ----------------------------------------------------------------------------------------
def test_t3_n_robots_merge_only_history_equals_schmidt():
    """(12) p1 (34) p3 (23) p2 (15) p5, with predictions in between (estimation.md §3.2)."""
    rng = np.random.default_rng(5)
    cfg = config()
    schedule = {3: [(1, 2)], 9: [(3, 4)], 15: [(2, 3)], 21: [(1, 5)]}
    sim = simulate(rng, 5, 30, DT, cfg, lambda k: schedule.get(k, []))
    private = {6: 1, 12: 3, 18: 2, 24: 5}  # landmark fixes by one robot at these steps
    events = list(sim.events)  # odometry and the four joint encounters
    for k, r in private.items():
        t = (k + 1) * DT
        x = sim.truth[r][k]
        d = np.array(LANDMARKS[10]) - x[:2]
        z = (np.hypot(*d) + 0.03, np.arctan2(d[1], d[0]) - x[2] - 0.01)
        events.append(LandmarkObservation(r, t, 10, *z, np.diag([0.05**2, 0.02**2])))
    events.sort(key=lambda e: (e.t, 0 if isinstance(e, OdometryInput) else 1))
    sim.events = events
    m = run_all(
        ["DCL-LM", "SCHMIDT-CCL", "CCL-LM"], sim, cfg, **{"SCHMIDT-CCL": {"use_landmarks": True}}
    )
    assert m["DCL-LM"].accounting.counts["robot"]["fused"] == 4
    assert max_diff(m["DCL-LM"], m["SCHMIDT-CCL"], range(1, 6)) < 1e-9
    for a, b in [(1, 2), (3, 4), (2, 3), (1, 5)]:
        np.testing.assert_allclose(
            m["DCL-LM"].cross_covariance(a, b), m["SCHMIDT-CCL"].covariance(a, b), atol=1e-9, rtol=0
        )
    assert max_diff(m["DCL-LM"], m["CCL-LM"], range(1, 6)) > 1e-4


# -- T4 / T5: Monte Carlo --------------------------------------------------------------------
def monte_carlo(names, runs, n_robots, steps, encounters, landmark_robots, options=None):
    cfg = config(gate=None)
    anees = {n: [] for n in names}
    pd_ok = True
    for seed in range(runs):
        sim = simulate(np.random.default_rng(100 + seed), n_robots, steps, DT, cfg, encounters,
                       landmark_robots=landmark_robots)  # fmt: skip
        for name in names:
            m = create(name, sim.initial, 0.0, cfg, **(options or {}).get(name, {}))
            est = replay(m, sim.events, sim.times)
            eps = [nees(errors(est[r][0], sim.truth[r]), est[r][1]) for r in m.robots]
            anees[name].append(np.mean(eps, axis=0))
            if hasattr(m, "cross_covariance"):
                for a in m.robots:
                    for b in m.robots:
                        if a < b:
                            Pab = m.cross_covariance(a, b)
                            joint = np.block([[m.estimate(a)[1], Pab], [Pab.T, m.estimate(b)[1]]])
                            pd_ok &= is_pd(joint)
    # time-averaged ANEES over runs (per-step ANEES averaged over robots and steps)
    return {n: float(np.mean(v)) for n, v in anees.items()}, pd_ok


RUNS = 25


def test_monte_carlo_anees_ccl_and_dcl_inside_bounds():
    lo, hi = anees_bounds(3, RUNS)
    result, _ = monte_carlo(
        ["CCL-LM", "DCL-LM", "CCL", "DCL"], RUNS, 2, 160, every(2, [(1, 2)]), landmark_robots=(1,)
    )
    print("ANEES (2 robots, landmarks for robot 1):", result, "bounds", (lo, hi))
    for name in ("CCL-LM", "DCL-LM", "CCL", "DCL"):
        assert lo <= result[name] <= hi, name


def test_monte_carlo_naive_is_overconfident():
    """Frequent mutual observations, both directions: NAIVE re-fuses the shared information."""
    lo, hi = anees_bounds(3, RUNS)
    both = lambda k: [(1, 2), (2, 1)]  # noqa: E731
    result, _ = monte_carlo(["NAIVE", "DCL"], RUNS, 2, 120, both, landmark_robots=())
    print("ANEES relative only, every step:", result, "bounds", (lo, hi))
    assert result["NAIVE"] > hi
    assert lo <= result["DCL"] <= hi


def test_t4_loops_three_robots_stay_pd_and_within_bounds():
    """Loop (12)(23)(13) repeated, landmarks for robot 1: every rebuilt pair covariance stays
    positive definite and the ANEES stays inside the bounds. DCL-LM (exact third-party
    bookkeeping, issue 13 §2) equals the Schmidt-CCL oracle; the optimal CCL-LM differs.

    The ablation without Luft's third-party scaling (step 4) is run too; in this scenario it was
    *not* overconfident (ANEES ≈ 3.1 vs 3.4 with scaling), so we only check that it changes the
    result — reported as such, not asserted as the reference's divergence.
    """
    lo, hi = anees_bounds(3, RUNS)
    cycle = {0: [(1, 2)], 1: [(2, 3)], 2: [(1, 3)]}
    result, pd_ok = monte_carlo(
        ["DCL-LM"], RUNS, 3, 150, lambda k: cycle[k % 3], landmark_robots=(1,)
    )
    assert pd_ok
    ablation, _ = monte_carlo(
        ["DCL-LM"], 5, 3, 150, lambda k: cycle[k % 3], landmark_robots=(1,),
        options={"DCL-LM": {"third_party": "none"}},
    )  # fmt: skip
    print("ANEES loops DCL-LM:", result, "without step 4:", ablation, "bounds", (lo, hi))
    cfg = config()
    sim = simulate(np.random.default_rng(9), 3, 150, DT, cfg, lambda k: cycle[k % 3],
                   landmark_robots=(1,))  # fmt: skip
    oracles = run_all(["DCL-LM", "CCL-LM", "SCHMIDT-CCL"], sim, cfg,
                      **{"SCHMIDT-CCL": {"use_landmarks": True}})  # fmt: skip
    gap = {name: max_diff(oracles["DCL-LM"], oracles[name], (1, 2, 3)) for name in oracles}
    print("loops: max |DCL-LM − oracle|:", gap)
    assert gap["SCHMIDT-CCL"] < 1e-9 < gap["CCL-LM"]
    assert lo <= result["DCL-LM"] <= hi
    assert ablation["DCL-LM"] != pytest.approx(result["DCL-LM"], abs=1e-3)


@pytest.mark.parametrize("midpoint", [True, False])
def test_dead_reckoning_matches_analytic_arc(midpoint):
    """Constant (v, ω) for 10 s: the DR mean lies on the analytic circle (midpoint: exactly on
    its chord points; Euler: first order, so the check is looser)."""
    cfg = config(midpoint=midpoint, input_mode="hold")
    v, w = 0.4, 0.3
    m = create("DR", {1: (np.zeros(3), 1e-4 * np.eye(3))}, 0.0, cfg)
    m.process(OdometryInput(1, 0.0, v, w))
    for k in range(1, 1001):
        m.process(OdometryInput(1, k * 0.01, v, w + (1e-12 if k % 2 else 0.0)))
    x, P = m.estimate(1, 10.0)
    T = 10.0
    exact = np.array([v / w * np.sin(w * T), v / w * (1 - np.cos(w * T)), w * T])
    tol = 1e-5 if midpoint else 5e-3
    np.testing.assert_allclose(x, exact, atol=tol)
    assert np.all(np.linalg.eigvalsh(P) > 0)
