"""MRCLAM figures: one panel per method, each with its own scale (dead reckoning drifts by tens
of metres and would flatten every other method on a shared axis), time in seconds from the start
of the span, the five robots in fixed distinct colours with a legend, and the unscored
calibration half shaded when the run is a holdout.

- `trajectories.png`: estimated x–y per robot (solid) over ground truth (thin dashed), landmarks;
- `errors.png`: position error ‖p̂ − p‖ per robot against time;
- `nees.png`: pose NEES per robot against time (log scale) with the two-sided 95 % χ²₃ interval
  of a single run and the expected value 3 (estimation.md §7.3).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from dcl_hil.eval.metrics import anees_bounds
from dcl_hil.eval.plots import errors, nees
from dcl_hil.eval.trajectory import Trajectory

ROBOT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
DPI = 110


def _color(robot: int) -> str:
    return ROBOT_COLORS[(robot - 1) % len(ROBOT_COLORS)]


def _panels(n: int, height: float) -> tuple[Figure, list]:
    cols = min(n, 2)
    rows = -(-n // cols)
    fig = Figure(figsize=(7.0 * cols, height * rows), layout="constrained")
    axes = list(fig.subplots(rows, cols, squeeze=False).ravel())
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig, axes[:n]


def _shade_unscored(ax, t0: float, scored_from: float | None) -> None:
    if scored_from is not None:
        ax.axvspan(0.0, scored_from - t0, color="k", alpha=0.06, lw=0, label="not scored")


def plot_trajectories(path, truth, tracks, t0: float, landmarks: np.ndarray) -> None:
    fig, axes = _panels(len(tracks), 6.0)
    for ax, (method, est) in zip(axes, tracks.items(), strict=True):
        for r in sorted(est):
            ax.plot(*truth[r].pose[:, :2].T, color=_color(r), lw=0.6, ls="--", alpha=0.6)
            ax.plot(*est[r].pose[:, :2].T, color=_color(r), lw=1.0, label=f"robot {r}")
        ax.scatter(*landmarks.T, marker="^", color="k", s=18, label="landmark")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{method} (dashed: ground truth)")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.savefig(path, dpi=DPI)


def plot_errors(path, truth, tracks, t0: float, scored_from: float | None) -> None:
    fig, axes = _panels(len(tracks), 3.6)
    for ax, (method, est) in zip(axes, tracks.items(), strict=True):
        _shade_unscored(ax, t0, scored_from)
        for r in sorted(est):
            e = errors(est[r], truth[r])
            ax.plot(est[r].t - t0, np.hypot(e[:, 0], e[:, 1]), color=_color(r), lw=0.8,
                    label=f"robot {r}")  # fmt: skip
        ax.set_title(method)
        ax.set_xlabel("time from start [s]")
        ax.set_ylabel("position error [m]")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="upper left")
    fig.savefig(path, dpi=DPI)


def plot_nees(path, truth, tracks, t0: float, scored_from: float | None) -> None:
    lo, hi = anees_bounds(3, 1)
    fig, axes = _panels(len(tracks), 3.6)
    for ax, (method, est) in zip(axes, tracks.items(), strict=True):
        _shade_unscored(ax, t0, scored_from)
        for r in sorted(est):
            ax.plot(est[r].t - t0, nees(est[r], truth[r]), color=_color(r), lw=0.6, alpha=0.8,
                    label=f"robot {r}")  # fmt: skip
        ax.axhspan(lo, hi, color="tab:green", alpha=0.08, label=f"95 % χ²₃: {lo:.2f}–{hi:.2f}")
        for b in (lo, hi):
            ax.axhline(b, color="k", ls="--", lw=0.8)
        ax.axhline(3.0, color="k", lw=0.8, label="expected 3")
        ax.set_yscale("log")
        ax.set_ylim(1e-3, None)  # the first seconds at rest sit near 1e-6 and would squash it
        ax.set_title(method)
        ax.set_xlabel("time from start [s]")
        ax.set_ylabel("pose NEES")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, ncol=4, loc="upper left")
    fig.savefig(path, dpi=DPI)


def save_mrclam(
    out: Path,
    truth: Mapping[int, Trajectory],
    tracks: Mapping[str, Mapping[int, Trajectory]],
    t0: float,
    landmarks: np.ndarray,
    scored_from: float | None = None,
) -> list[Path]:
    """trajectories.png, errors.png and nees.png in `out` (module doc)."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "trajectories.png", out / "errors.png", out / "nees.png"]
    plot_trajectories(paths[0], truth, tracks, t0, landmarks)
    plot_errors(paths[1], truth, tracks, t0, scored_from)
    plot_nees(paths[2], truth, tracks, t0, scored_from)
    return paths
