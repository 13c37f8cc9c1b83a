"""Synthetic multi-robot runs for the estimator tests: truth, noisy inputs, measurements.

The truth follows the filters' own discrete model with the same step, and input noise is drawn
with the covariance the filters assume, so the only model mismatch left is linearization.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dcl_hil.estimator.events import LandmarkObservation, OdometryInput, RobotObservation
from dcl_hil.estimator.models import motion, wrap


@dataclass
class SimRun:
    events: list
    times: np.ndarray  # evaluation times (after each step's events)
    truth: dict  # robot -> (K, 3)
    initial: dict  # robot -> (x0_estimate, P0)


def simulate(
    rng: np.random.Generator,
    n_robots: int,
    steps: int,
    dt: float,
    config,
    encounters,  # callable(k) -> list of (observer, observed) at step k
    landmark_robots=(),  # robots that see every landmark each `landmark_every` steps
    landmark_every: int = 3,
    R=None,
    P0=None,
) -> SimRun:
    R = np.diag([0.05**2, 0.02**2]) if R is None else R
    P0 = np.diag([0.05**2, 0.05**2, 0.02**2]) if P0 is None else P0
    robots = list(range(1, n_robots + 1))
    x = {r: np.array([1.5 * r, 0.5 * (r % 2), 0.3 * r]) for r in robots}
    initial = {}
    for r in robots:
        initial[r] = (x[r] + rng.multivariate_normal(np.zeros(3), P0), P0.copy())
    truth = {r: np.zeros((steps, 3)) for r in robots}
    events = []
    q = np.array([config.noise.q_v, config.noise.q_w]) / dt
    times = np.zeros(steps)
    for k in range(steps):
        t = (k + 1) * dt
        times[k] = t
        for r in robots:
            u = np.array([0.3 + 0.1 * np.sin(0.05 * k + r), 0.25 * np.sin(0.03 * k * r + r)])
            x[r] = motion(x[r], u[0], u[1], dt, config.midpoint)[0]
            um = u + rng.normal(0.0, np.sqrt(q))
            # "interval" semantics: the input measured at t drives (t − dt, t]
            events.append(OdometryInput(r, t, float(um[0]), float(um[1])))
            truth[r][k] = x[r]
        if k % landmark_every == 0:
            for r in landmark_robots:
                for lid, L in config.landmarks.items():
                    d = np.asarray(L) - x[r][:2]
                    z = np.array([np.hypot(*d), wrap(np.arctan2(d[1], d[0]) - x[r][2])])
                    z = z + rng.multivariate_normal(np.zeros(2), R)
                    events.append(LandmarkObservation(r, t, lid, float(z[0]), float(z[1]), R))
        for i, j in encounters(k):
            d = x[j][:2] - x[i][:2]
            z = np.array([np.hypot(*d), wrap(np.arctan2(d[1], d[0]) - x[i][2])])
            z = z + rng.multivariate_normal(np.zeros(2), R)
            events.append(RobotObservation(i, j, t, float(z[0]), float(z[1]), R))
    return SimRun(events, times, truth, initial)
