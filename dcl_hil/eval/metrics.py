"""Metrics of estimation.md §7: Table I per axis, APE, heading, NEES/ANEES with χ² bounds, NIS,
RMSE/RMTE, and the communication figures.

Conventions: errors e = x̂ − x, heading wrapped; "var_x" is the sample variance of e_x (an error
variance, which cannot exceed RMSE²·K/(K−1)); the mean filter variance is "filter_var_x". NEES is
the 3-dof pose NEES; for a single run we report its time average and the fraction of epochs with
ε ≤ χ²₃(0.95) ("nees_in_bounds"); Monte Carlo ANEES bounds come from `anees_bounds`. `team` is the
mean over robots of every per-robot figure.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from dcl_hil.estimator.chi2 import chi2_ppf
from dcl_hil.estimator.models import wrap_array


def errors(x_est: np.ndarray, x_true: np.ndarray) -> np.ndarray:
    e = np.asarray(x_est, dtype=float) - np.asarray(x_true, dtype=float)
    e[:, 2] = wrap_array(e[:, 2])
    return e


def nees(e: np.ndarray, P: np.ndarray, dims=(0, 1, 2)) -> np.ndarray:
    """ε_k = e_kᵀ P_k⁻¹ e_k over the chosen state dimensions."""
    d = list(dims)
    ee = e[:, d]
    PP = P[:, d][:, :, d]
    return np.einsum("ki,ki->k", ee, np.linalg.solve(PP, ee[..., None])[..., 0])


def anees_bounds(n: int, runs: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided p interval of the ANEES over `runs` Monte Carlo runs, state dimension n."""
    a = (1.0 - p) / 2.0
    return chi2_ppf(a, runs * n) / runs, chi2_ppf(1.0 - a, runs * n) / runs


def robot_metrics(x_est: np.ndarray, P_est: np.ndarray, x_true: np.ndarray) -> dict[str, float]:
    """Per-robot figures over the evaluation epochs given (already masked)."""
    e = errors(x_est, x_true)
    pos = np.hypot(e[:, 0], e[:, 1])
    eps = nees(e, P_est)
    rmse_pos = float(np.sqrt(np.mean(pos**2)))
    rmte = float(np.sqrt(np.mean(P_est[:, 0, 0] + P_est[:, 1, 1])))
    return {
        "rmse_x": float(np.sqrt(np.mean(e[:, 0] ** 2))),
        "rmse_y": float(np.sqrt(np.mean(e[:, 1] ** 2))),
        "var_x": float(np.var(e[:, 0], ddof=1)),
        "var_y": float(np.var(e[:, 1], ddof=1)),
        "max_err_x": float(np.max(np.abs(e[:, 0]))),
        "max_err_y": float(np.max(np.abs(e[:, 1]))),
        "filter_var_x": float(np.mean(P_est[:, 0, 0])),
        "filter_var_y": float(np.mean(P_est[:, 1, 1])),
        "rmse_pos": rmse_pos,
        "rmse_theta": float(np.sqrt(np.mean(e[:, 2] ** 2))),
        "ape_mean": float(np.mean(pos)),
        "ape_median": float(np.median(pos)),
        "ape_p95": float(np.percentile(pos, 95)),
        "ape_max": float(np.max(pos)),
        "ape_final": float(pos[-1]),
        "mean_nees": float(np.mean(eps)),
        "nees_in_bounds": float(np.mean(eps <= chi2_ppf(0.95, 3))),
        "mean_nees_pos": float(np.mean(nees(e, P_est, (0, 1)))),
        "rmte": rmte,
        "rmse_over_rmte": rmse_pos / rmte if rmte > 0 else float("inf"),
        "epochs": len(e),
    }


def team_metrics(per_robot: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Mean over robots of every per-robot figure."""
    keys = next(iter(per_robot.values())).keys()
    return {k: float(np.mean([m[k] for m in per_robot.values()])) for k in keys}


def nis_summary(values, dof: int = 2) -> dict[str, float]:
    """Mean NIS, fraction ≤ χ²_dof(0.95), and count (expect ≈ dof and ≈ 0.95)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"count": 0, "mean": float("nan"), "in_bounds": float("nan")}
    return {
        "count": int(v.size),
        "mean": float(np.mean(v)),
        "median": float(np.median(v)),
        "in_bounds": float(np.mean(v <= chi2_ppf(0.95, dof))),
    }


def bandwidth_reduction(
    event_bytes_per_s: float, n_robots: int, broadcast_hz: float, broadcast_size: int
) -> float:
    """1 − (DCL bytes/s) / (N · f_b · S_bc), estimation.md §7.5."""
    return 1.0 - event_bytes_per_s / (n_robots * broadcast_hz * broadcast_size)


def method_metrics(
    estimates: Mapping[int, tuple[np.ndarray, np.ndarray]],
    truth: Mapping[int, tuple[np.ndarray, np.ndarray]],
) -> dict[str, dict[str, float]]:
    """{"robot1": {...}, …, "team": {...}} from replay output and {robot: (pose, mask)}."""
    out = {}
    for r, (xs, Ps) in estimates.items():
        pose, mask = truth[r]
        out[f"robot{r}"] = robot_metrics(xs[mask], Ps[mask], pose[mask])
    out["team"] = team_metrics(out)
    return out
