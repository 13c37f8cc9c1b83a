"""Motion and measurement models of the paper (estimation.md §1.1–1.2), with their Jacobians.

Unicycle motion with the midpoint heading φ = θ + ωΔt/2 (second order on arcs) or Euler (φ = θ);
every filter in this package takes the same choice from `FilterConfig.midpoint`, which the
DCL = CCL equality needs. Measurements are range–bearing, predicted as in §1.2 (the paper's eq. 4
gives the Cartesian point in robot 1's frame; we predict its range and bearing).
Small fixed-size algebra is written with `math` on scalars: at 3×3 it is several times cheaper than
numpy dispatch, and the filters call it hundreds of thousands of times on MRCLAM.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap(angle: float) -> float:
    """Wrap to (−π, π] (REP 103)."""
    a = math.fmod(angle + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


def wrap_array(angle: np.ndarray) -> np.ndarray:
    """Vectorized `wrap` to (−π, π]."""
    a = np.mod(np.asarray(angle, dtype=float) + np.pi, TWO_PI)
    a = np.where(a <= 0.0, a + TWO_PI, a)
    return a - np.pi


@dataclass(frozen=True, slots=True)
class ProcessNoise:
    """Input noise as spectral densities, so a step cut into pieces adds the same total variance.

    q_v [m²/s] and q_w [rad²/s] are the densities of V and ω: a step of length Δt gets the input
    covariance Q = diag(q_v, q_w)/Δt (the variance of a white-noise average over Δt), i.e. the
    rule "a partial step δ of an encoder interval Δt_E gets Q·(Δt_E/δ)" of estimation.md §1.1.
    q_theta [rad²/s] is an optional heading random walk added directly to Σ_θθ.

    Wheel slip and command tracking errors grow with the motion (the odometry error model of
    Borenstein and Kelly: variance per metre driven and per radian turned), so each density may
    grow with the step's |V| and |ω|: q_v(V, ω) = q_v + q_v_per_v·|V| + q_v_per_w·|ω|, likewise
    q_w. Over a step the added variance is then q_v·Δt + q_v_per_v·(distance) + q_v_per_w·(angle
    turned). All four default to 0 (a constant density, the paper's model).
    """

    q_v: float
    q_w: float
    q_theta: float = 0.0
    q_v_per_v: float = 0.0  # [m²/s per m/s] = forward variance per metre driven
    q_v_per_w: float = 0.0  # [m²/s per rad/s] = forward variance per radian turned
    q_w_per_v: float = 0.0  # [rad²/s per m/s] = heading variance per metre driven
    q_w_per_w: float = 0.0  # [rad²/s per rad/s] = heading variance per radian turned

    def densities(self, v: float, w: float) -> tuple[float, float]:
        """(q_v, q_w) for a step with inputs V = v, ω = w."""
        if not (self.q_v_per_v or self.q_v_per_w or self.q_w_per_v or self.q_w_per_w):
            return self.q_v, self.q_w
        av, aw = abs(v), abs(w)
        return (
            self.q_v + self.q_v_per_v * av + self.q_v_per_w * aw,
            self.q_w + self.q_w_per_v * av + self.q_w_per_w * aw,
        )

    @classmethod
    def per_sample(cls, sigma_v: float, sigma_w: float, dt: float, q_theta: float = 0.0):
        """The paper's Q = diag(σ_V², σ_ω²) for input samples that are averages over `dt` s."""
        return cls(sigma_v**2 * dt, sigma_w**2 * dt, q_theta)

    def input_cov(self, dt: float, v: float = 0.0, w: float = 0.0) -> np.ndarray:
        """Q for a step of `dt` > 0 s with inputs V = v, ω = w."""
        q_v, q_w = self.densities(v, w)
        return np.array([[q_v / dt, 0.0], [0.0, q_w / dt]])


def motion(
    x: np.ndarray, v: float, w: float, dt: float, midpoint: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One unicycle step (paper eq. 1): (x⁺, F = ∂f/∂X, G = ∂f/∂u) as in estimation.md §1.1."""
    th = float(x[2])
    phi = th + 0.5 * w * dt if midpoint else th
    c, s = math.cos(phi), math.sin(phi)
    vdt = v * dt
    h = 0.5 * vdt * dt if midpoint else 0.0
    x_new = np.array([x[0] + vdt * c, x[1] + vdt * s, wrap(th + w * dt)])
    F = np.array([[1.0, 0.0, -vdt * s], [0.0, 1.0, vdt * c], [0.0, 0.0, 1.0]])
    G = np.array([[dt * c, -h * s], [dt * s, h * c], [0.0, dt]])
    return x_new, F, G


def predict(
    x: np.ndarray,
    P: np.ndarray,
    v: float,
    w: float,
    dt: float,
    midpoint: bool,
    noise: ProcessNoise,
    jacobian: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(x⁺, P⁺ = F P Fᵀ + G Q Gᵀ (+ q_θΔt on Σ_θθ), F) for one step of `dt` > 0 s (paper eq. 1–2).

    The same step as `motion` + `process_cov`, written out entrywise because the filters call it
    at every input and every evaluation sample: F = I + f e₃ᵀ with f = (−VΔt sin φ, VΔt cos φ, 0),
    so F P Fᵀ = P + f cᵀ + c fᵀ + P_θθ f fᵀ with c = P e₃ (P symmetric; its upper triangle is
    read), and G Q Gᵀ = Σ_k Q_kk g_k g_kᵀ over the two columns g_k of G. P⁺ is exactly symmetric.
    Equal to `symmetrize(F @ P @ F.T + process_cov(G, dt, noise))` up to rounding (tested).
    `jacobian=False` skips building F (None), for callers that only need the belief.
    """
    th = float(x[2])
    phi = th + 0.5 * w * dt if midpoint else th
    c, s = math.cos(phi), math.sin(phi)
    vdt = v * dt
    h = 0.5 * vdt * dt if midpoint else 0.0
    x_new = np.array([x[0] + vdt * c, x[1] + vdt * s, wrap(th + w * dt)])
    (p00, p01, p02), (_, p11, p12), (_, _, p22) = P.tolist()
    a, b = -vdt * s, vdt * c  # f = ∂x⁺/∂θ
    g0, g1 = dt * c, dt * s  # g_V = ∂x⁺/∂V = (g0, g1, 0)
    k0, k1, k2 = -h * s, h * c, dt  # g_ω = ∂x⁺/∂ω
    qv, qw = noise.densities(v, w)
    qv, qw = qv / dt, qw / dt  # Q = diag(q_v, q_w)/Δt
    q01 = p01 + a * p12 + b * p02 + a * b * p22 + qv * g0 * g1 + qw * k0 * k1
    q02 = p02 + a * p22 + qw * k0 * k2
    q12 = p12 + b * p22 + qw * k1 * k2
    P_new = np.array(
        [
            [p00 + 2.0 * a * p02 + a * a * p22 + qv * g0 * g0 + qw * k0 * k0, q01, q02],
            [q01, p11 + 2.0 * b * p12 + b * b * p22 + qv * g1 * g1 + qw * k1 * k1, q12],
            [q02, q12, p22 + qw * k2 * k2 + noise.q_theta * dt],
        ]
    )
    F = np.array([[1.0, 0.0, a], [0.0, 1.0, b], [0.0, 0.0, 1.0]]) if jacobian else None
    return x_new, P_new, F


def process_cov(
    G: np.ndarray, dt: float, noise: ProcessNoise, v: float = 0.0, w: float = 0.0
) -> np.ndarray:
    """G Q Gᵀ (paper eq. 2) plus the optional heading random walk, for a step of `dt` s with
    inputs V = v, ω = w."""
    if dt <= 0.0:
        return np.zeros((3, 3))
    Qx = G @ noise.input_cov(dt, v, w) @ G.T
    Qx[2, 2] += noise.q_theta * dt
    return Qx


def range_bearing(
    x1: np.ndarray, p2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Predicted z = [ρ, φ] of point p2 seen from pose x1, with H1 (2×3) and H2 (2×2, ∂/∂p2).

    None when the two positions coincide (ρ = 0: the bearing is undefined).
    """
    dx, dy = float(p2[0] - x1[0]), float(p2[1] - x1[1])
    q = dx * dx + dy * dy
    if q < 1e-18:
        return None
    rho = math.sqrt(q)
    z = np.array([rho, wrap(math.atan2(dy, dx) - float(x1[2]))])
    H2 = np.array([[dx / rho, dy / rho], [-dy / q, dx / q]])
    H1 = np.array([[-dx / rho, -dy / rho, 0.0], [dy / q, -dx / q, -1.0]])
    return z, H1, H2


def relative_model(
    x1: np.ndarray, x2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Robot 1 observes robot 2 (paper eq. 4, range–bearing): ẑ, H1 (2×3), H2 (2×3)."""
    out = range_bearing(x1, x2[:2])
    if out is None:
        return None
    z, H1, H2p = out
    return z, H1, np.hstack([H2p, np.zeros((2, 1))])


def landmark_model(x1: np.ndarray, landmark: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Robot 1 observes the known static landmark L_k (paper eq. 11): ẑ, H1 (2×3)."""
    out = range_bearing(x1, landmark)
    if out is None:
        return None
    return out[0], out[1]


def innovation(z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
    """r = z − ẑ with the bearing wrapped."""
    return np.array([z[0] - z_hat[0], wrap(float(z[1] - z_hat[1]))])
