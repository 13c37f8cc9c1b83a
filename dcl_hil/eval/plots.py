"""Headless figures of a run (matplotlib, object API, no pyplot): trajectories in the room like
the paper's figure, per-axis errors with 3σ bands, NEES with χ² bounds (ros-outputs.md §9).

Inputs are plain arrays: `truth[robot] = Trajectory(t, pose)`, `estimates[method][robot] =
Trajectory(t, pose, cov)` (`Track` here is the same class), with poses (K, 3) = x, y, θ in `map`
and covariances (K, 3, 3). Errors are taken at the estimate times against ground truth
interpolated there (heading through the unwrapped angle), θ errors wrapped to (−π, π]. Colours
are fixed per method so figures are comparable.

Margins are fixed in inches (`_margins`) instead of matplotlib's constrained layout, which
measured every tick label of every panel twice more per figure: over half of a run's plotting
time for the same picture.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from dcl_hil.estimator.models import wrap_array
from dcl_hil.eval import metrics
from dcl_hil.eval.trajectory import Trajectory as Track

COLORS = {
    "GT": "black",
    "DR": "tab:gray",
    "SL": "tab:brown",
    "CCL": "tab:blue",
    "CCL-LM": "tab:cyan",
    "DCL": "tab:red",
    "DCL-LM": "tab:orange",
    "NAIVE": "tab:purple",
}
_EXTRA = ("tab:green", "tab:pink", "tab:olive")
DPI = 120


def _color(method: str, methods: Sequence[str]) -> str:
    if method in COLORS:
        return COLORS[method]
    others = [m for m in methods if m not in COLORS]
    return _EXTRA[others.index(method) % len(_EXTRA)]


def errors(est: Track, truth: Track) -> np.ndarray:
    """est − truth at the estimate times (K, 3), θ wrapped; NaN outside the truth's time span."""
    th = np.unwrap(truth.pose[:, 2])
    gt = np.column_stack([np.interp(est.t, truth.t, c) for c in (*truth.pose[:, :2].T, th)])
    e = est.pose - gt
    e[:, 2] = wrap_array(e[:, 2])
    e[(est.t < truth.t[0]) | (est.t > truth.t[-1])] = np.nan
    return e


def nees(est: Track, truth: Track, dof: int = 3) -> np.ndarray:
    """ε_k = eᵀP⁻¹e over the pose (dof 3) or the position block (dof 2)."""
    return metrics.nees(errors(est, truth), est.cov, dims=tuple(range(dof)))


def _margins(
    fig: Figure,
    *,
    left: float = 0.75,
    right: float = 0.15,
    top: float = 0.4,
    bottom: float = 0.55,
    wspace: float = 0.0,
    hspace: float = 0.0,
) -> None:
    """Place the panels with margins and gaps given in inches (not fractions of the figure),
    so a figure that grows with robots or methods keeps the same room for labels and legend."""
    width, height = fig.get_size_inches()
    rows, cols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    panel_w = (width - left - right - wspace * (cols - 1)) / cols
    panel_h = (height - top - bottom - hspace * (rows - 1)) / rows
    fig.subplots_adjust(
        left=left / width,
        right=1 - right / width,
        top=1 - top / height,
        bottom=bottom / height,
        wspace=wspace / panel_w,
        hspace=hspace / panel_h,
    )


def _methods(estimates: Mapping[str, Mapping[int, Track]]) -> list[str]:
    return list(estimates)


def plot_trajectories(
    path: str | Path,
    truth: Mapping[int, Track],
    estimates: Mapping[str, Mapping[int, Track]],
    *,
    room: tuple[float, float, float, float] = (0.0, 0.0, 6.0, 7.0),
    obstacles: Sequence[tuple[float, float, float, float]] = (),
    landmarks: np.ndarray | Sequence[Sequence[float]] = (),
    events: Mapping[int, np.ndarray] | None = None,
) -> Figure:
    """One panel per robot: room outline (x0, y0, x1, y1), obstacles (cx, cy, size_x, size_y),
    landmarks (L, 2), ground truth and every method; start ○, end ×; `events[robot]` are the
    mutual-observation times, marked on the ground truth."""
    robots = sorted(truth)
    methods = _methods(estimates)
    fig = Figure(figsize=(6.0 * len(robots) + 1.6, 6.5))
    axes = fig.subplots(1, len(robots), squeeze=False)[0]
    _margins(fig, right=1.75, wspace=0.75)
    lm = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    x0, y0, x1, y1 = room
    for ax, r in zip(axes, robots, strict=True):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=2, ec="k"))
        for cx, cy, sx, sy in obstacles:
            ax.add_patch(Rectangle((cx - sx / 2, cy - sy / 2), sx, sy, fc="0.7", ec="k"))
        if len(lm):
            ax.plot(lm[:, 0], lm[:, 1], "k^", ms=9, label="landmarks")
        g = truth[r]
        ax.plot(g.pose[:, 0], g.pose[:, 1], "--", color=COLORS["GT"], lw=2.0, zorder=5,
                label="ground truth")  # fmt: skip
        ax.plot(g.pose[0, 0], g.pose[0, 1], "ko", ms=7, zorder=6, label="start")
        ax.plot(g.pose[-1, 0], g.pose[-1, 1], "kx", ms=9, mew=2, zorder=6, label="end")
        if events and r in events and len(events[r]):
            ex = np.interp(events[r], g.t, g.pose[:, 0])
            ey = np.interp(events[r], g.t, g.pose[:, 1])
            ax.plot(ex, ey, "o", mfc="none", mec="tab:green", mew=2, ms=9, zorder=7,
                    label="mutual observation")  # fmt: skip
        for m in methods:
            if r not in estimates[m]:
                continue
            p = estimates[m][r].pose
            c = _color(m, methods)
            ax.plot(p[:, 0], p[:, 1], color=c, lw=1.3, label=m)
            ax.plot(p[0, 0], p[0, 1], "o", color=c, ms=5)
            ax.plot(p[-1, 0], p[-1, 1], "x", color=c, ms=7, mew=2)
        ax.set_aspect("equal")
        pad = 0.3
        ax.set_xlim(x0 - pad, x1 + pad)
        ax.set_ylim(y0 - pad, y1 + pad)
        ax.set_xlabel("x [m] (map)")
        ax.set_ylabel("y [m] (map)")
        ax.set_title(f"Robot {r}", y=1.0)
        ax.grid(alpha=0.3)
    _legend(axes)
    fig.savefig(path, dpi=DPI)
    return fig


def _legend(axes: Sequence) -> None:
    """One legend beside the last panel with every label of every panel, once."""
    seen: dict[str, object] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    axes[-1].legend(seen.values(), seen.keys(), loc="upper left", bbox_to_anchor=(1.01, 1.0),
                    fontsize=9)  # fmt: skip


def plot_errors(
    path: str | Path,
    robot: int,
    truth: Track,
    estimates: Mapping[str, Track],
    *,
    reuse: Figure | None = None,
) -> Figure:
    """Rows x, y, θ; one column per method: e(t) with ±3σ from the filter; titles give the RMSE
    and the fraction of epochs inside ±3σ. `reuse`: a figure this function drew for the same
    methods, emptied and drawn again (the same picture as a new one, without making its 21
    panels and their tick objects again: most of a figure's cost)."""
    methods = list(estimates)
    if reuse is None:
        fig = Figure(figsize=(2.8 * len(methods) + 1.0, 7.0))
        axes = fig.subplots(3, len(methods), squeeze=False, sharex=True, sharey="row")
        _margins(fig, left=0.85, top=0.65, wspace=0.12, hspace=0.12)
    else:
        fig = _emptied(reuse)
        axes = np.reshape(fig.axes, (3, len(methods)))
    units = ("m", "m", "rad")
    for j, m in enumerate(methods):
        est = estimates[m]
        e = errors(est, truth)
        sig = None if est.cov is None else np.sqrt(np.diagonal(est.cov, axis1=1, axis2=2))
        c = _color(m, methods)
        for i, name in enumerate("xyθ"):
            ax = axes[i, j]
            ok = np.isfinite(e[:, i])
            rmse = float(np.sqrt(np.mean(e[ok, i] ** 2))) if ok.any() else float("nan")
            label = f"RMSE {rmse:.3f} {units[i]}"
            if sig is not None:
                ax.fill_between(est.t, -3 * sig[:, i], 3 * sig[:, i], color=c, alpha=0.2, lw=0)
                inside = float(np.mean(np.abs(e[ok, i]) <= 3 * sig[ok, i])) if ok.any() else 0.0
                label += f", {100 * inside:.0f} % in ±3σ"
            ax.plot(est.t, e[:, i], color=c, lw=1.0)
            ax.axhline(0.0, color="k", lw=0.6)
            ax.text(0.02, 0.97, label, transform=ax.transAxes, va="top", fontsize=9,
                    bbox={"fc": "white", "alpha": 0.8, "lw": 0})  # fmt: skip
            if i == 0:
                ax.set_title(m, fontsize=12, color=c, y=1.0)  # y: no auto-placement pass
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(f"e_{name} [{units[i]}]")
            if i == 2:
                ax.set_xlabel("t [s]")
    fig.suptitle(f"Robot {robot}: estimate − ground truth, shaded ±3σ (filter)")
    fig.savefig(path, dpi=DPI)
    return fig


def _emptied(fig: Figure) -> Figure:
    """`fig` with its data and data limits gone, as `plot_errors` makes it new: panels, labels
    and tick objects kept, the view limits found again from what is drawn next."""
    for ax in fig.axes:
        for artist in [*ax.lines, *ax.collections, *ax.texts]:
            artist.remove()
        ax.relim()
    return fig


def plot_errors_each(
    out_dir: str | Path,
    truth: Mapping[int, Track],
    estimates: Mapping[str, Mapping[int, Track]],
) -> list[Path]:
    """errors_robotN.png for every robot, in `out_dir`: a robot with the same methods as the one
    before is drawn on its figure again (`plot_errors(reuse=)`)."""
    paths, fig, drawn_for = [], None, None
    for r in sorted(truth):
        per_robot = {m: e[r] for m, e in estimates.items() if r in e}
        path = Path(out_dir) / f"errors_robot{r}.png"
        reuse = fig if list(per_robot) == drawn_for else None
        fig, drawn_for = plot_errors(path, r, truth[r], per_robot, reuse=reuse), list(per_robot)
        paths.append(path)
    return paths


def nees_bounds(dof: int, n_runs: int = 1) -> tuple[float, float]:
    """Two-sided 95 % interval of the (average over n_runs) NEES (estimation.md §7.3)."""
    lo, hi = metrics.anees_bounds(dof, n_runs)
    return float(lo), float(hi)


def plot_nees(
    path: str | Path,
    truth: Mapping[int, Track],
    estimates: Mapping[str, Mapping[int, Track]],
    *,
    dof: int = 3,
    n_runs: int = 1,
    nees_values: Mapping[str, Mapping[int, tuple[np.ndarray, np.ndarray]]] | None = None,
) -> Figure:
    """One panel per robot, NEES of every method with a covariance (log scale), the one-sided 95 %
    line χ²_n(0.95) and, for n_runs > 1 (ANEES over Monte Carlo runs, pass `nees_values[method]
    [robot] = (t, ε̄)`), the two-sided bounds."""
    robots = sorted(truth)
    methods = _methods(estimates)
    fig = Figure(figsize=(6.5 * len(robots) + 1.6, 4.5))
    axes = fig.subplots(1, len(robots), squeeze=False, sharey=True)[0]
    _margins(fig, right=1.75, wspace=0.75)
    one_sided = float(metrics.chi2_ppf(0.95, dof))
    for ax, r in zip(axes, robots, strict=True):
        for m in methods:
            if nees_values is not None and r in nees_values.get(m, {}):
                t, eps = nees_values[m][r]
            elif r in estimates[m] and estimates[m][r].cov is not None:
                t, eps = estimates[m][r].t, nees(estimates[m][r], truth[r], dof)
            else:
                continue
            ax.plot(t, eps, color=_color(m, methods), lw=1.0, label=m)
        if n_runs == 1:
            ax.axhline(
                one_sided,
                color="k",
                ls="--",
                lw=1,
                label=rf"$\chi^2_{dof}(0.95)$ = {one_sided:.2f}",
            )
        else:
            lo, hi = nees_bounds(dof, n_runs)
            for b in (lo, hi):
                ax.axhline(b, color="k", ls="--", lw=1)
            ax.axhspan(lo, hi, color="k", alpha=0.07, label=f"95 % bounds, {n_runs} runs")
        ax.axhline(dof, color="k", lw=0.6, label=f"expected = {dof}")
        ax.set_yscale("log")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("ANEES" if n_runs > 1 else f"NEES (n = {dof})")
        ax.set_title(f"Robot {r}", y=1.0)
        ax.grid(alpha=0.3, which="both")
    _legend(axes)
    fig.savefig(path, dpi=DPI)
    return fig


Figures = tuple[Callable[..., list[Path]], tuple, dict]  # (writes files, args, kwargs)


def _one(plot: Callable[..., Figure], path: Path, *args: Any, **kwargs: Any) -> list[Path]:
    plot(path, *args, **kwargs)
    return [path]


def figures(
    out_dir: str | Path,
    truth: Mapping[int, Track],
    estimates: Mapping[str, Mapping[int, Track]],
    **room_kwargs: object,
) -> list[Figures]:
    """What `save_all` draws, for `draw` in any process: trajectories.png, errors_robotN.png per
    robot (one entry: they share a figure) and nees.png in `out_dir` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [
        (_one, (plot_trajectories, out / "trajectories.png", truth, estimates), room_kwargs),
        (plot_errors_each, (out, truth, estimates), {}),
        (_one, (plot_nees, out / "nees.png", truth, estimates), {}),
    ]


def draw(write: Callable[..., list[Path]], args: tuple, kwargs: dict) -> list[Path]:
    """One entry of `figures`: the files written (the figures stay in this process)."""
    return write(*args, **kwargs)


def save_all(
    out_dir: str | Path,
    truth: Mapping[int, Track],
    estimates: Mapping[str, Mapping[int, Track]],
    *,
    pool: Any = None,
    **room_kwargs: object,
) -> list[Path]:
    """trajectories.png, errors_robotN.png per robot and nees.png in `out_dir`; drawn by
    `pool.map(draw, figures)` when given (an `experiment.executor` executor: one entry per
    process), the error figures, the largest, first."""
    todo = figures(out_dir, truth, estimates, **room_kwargs)
    if pool is None:
        return [p for entry in todo for p in draw(*entry)]
    order = [1, 0, 2]
    drawn = dict(zip(order, pool.map(draw, [todo[k] for k in order]), strict=True))
    return [p for k in range(len(todo)) for p in drawn[k]]
