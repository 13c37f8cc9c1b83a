"""Plots (matplotlib, Agg): trajectories against ground truth, position errors with 3σ, NEES."""

from __future__ import annotations

import pathlib
from collections.abc import Mapping

import numpy as np

from dcl_hil.eval.metrics import errors, nees


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_method(
    name: str,
    grid: np.ndarray,
    estimates: Mapping[int, tuple[np.ndarray, np.ndarray]],
    truth: Mapping[int, tuple[np.ndarray, np.ndarray]],
    outdir: pathlib.Path,
) -> list[pathlib.Path]:
    """<name>_traj.png (estimate vs truth per robot) and <name>_errors.png (|e_pos| with the
    3σ bound of the position covariance, and the pose NEES with χ²₃(0.95))."""
    plt = _pyplot()
    robots = sorted(estimates)
    t = grid - grid[0]
    fig, axes = plt.subplots(1, len(robots), figsize=(3.2 * len(robots), 3.4), squeeze=False)
    for ax, r in zip(axes[0], robots, strict=True):
        pose, mask = truth[r]
        xs = estimates[r][0]
        ax.plot(pose[mask, 0], pose[mask, 1], "k-", lw=0.8, label="truth")
        ax.plot(xs[:, 0], xs[:, 1], "-", lw=0.8, label=name)
        ax.set_title(f"robot {r}")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    traj = outdir / f"{name}_traj.png"
    fig.savefig(traj, dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, len(robots), figsize=(3.2 * len(robots), 4.8), squeeze=False)
    for k, r in enumerate(robots):
        pose, mask = truth[r]
        xs, Ps = estimates[r]
        e = errors(xs[mask], pose[mask])
        sigma = np.sqrt(Ps[mask, 0, 0] + Ps[mask, 1, 1])
        axes[0][k].plot(t[mask], np.hypot(e[:, 0], e[:, 1]), lw=0.7, label="|e_pos|")
        axes[0][k].plot(t[mask], 3 * sigma, "r--", lw=0.7, label="3σ")
        axes[0][k].set_title(f"robot {r}")
        axes[1][k].semilogy(t[mask], nees(e, Ps[mask]), lw=0.5)
        axes[1][k].axhline(7.81, color="r", ls="--", lw=0.7)
        axes[1][k].set_xlabel("t [s]")
    axes[0][0].set_ylabel("position error [m]")
    axes[1][0].set_ylabel("pose NEES")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    errs = outdir / f"{name}_errors.png"
    fig.savefig(errs, dpi=110)
    plt.close(fig)
    return [traj, errs]
