"""Centre fit -> (range, bearing) measurement and covariance (reference §6.4).

The centre and its covariance are moved from `laser` into `base_link` with the static mount
transform, then ρ = ‖c‖, φ = atan2(c_y, c_x), R_z = J_p Cov(c) J_pᵀ + R_extra. R_extra covers what
the fit cannot see (stamp error × speed, motion during the arc, mounting, association mistakes).
"""

from __future__ import annotations

import numpy as np


def to_base_link(
    centre: np.ndarray, cov: np.ndarray, mount: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Apply the `base_link -> laser` mount (x, y, yaw) to centres (m, 2), covariances (m, 2, 2)."""
    mx, my, yaw = mount
    if mx == 0.0 and my == 0.0 and yaw == 0.0:
        return centre, cov  # the identity mount (the default) needs no arithmetic
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    return centre @ rot.T + np.array([mx, my]), rot @ cov @ rot.T


def range_bearing(
    centre: np.ndarray, cov: np.ndarray, r_extra: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ρ (m,), φ (m,), R_z (m, 2, 2) of centres (m, 2) with covariances (m, 2, 2)."""
    cx, cy = centre[:, 0], centre[:, 1]
    q = cx * cx + cy * cy
    rho = np.sqrt(q)
    jp = np.empty((len(q), 2, 2))
    jp[:, 0, 0], jp[:, 0, 1] = cx / rho, cy / rho
    jp[:, 1, 0], jp[:, 1, 1] = -cy / q, cx / q
    rz = jp @ cov @ jp.transpose(0, 2, 1)
    rz[:, 0, 0] += r_extra[0] ** 2
    rz[:, 1, 1] += r_extra[1] ** 2
    return rho, np.arctan2(cy, cx), 0.5 * (rz + rz.transpose(0, 2, 1))
