"""Plots: the numbers behind them, files written, number of panels."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.eval.plots import (
    Track,
    errors,
    nees,
    nees_bounds,
    plot_errors,
    plot_nees,
    plot_trajectories,
    save_all,
)

METHODS = ("DCL", "DCL-LM", "CCL", "DR", "SL", "CCL-LM", "NAIVE")


def _run(seed: int = 0):
    rng = np.random.default_rng(seed)
    t_gt = np.arange(0, 21.6, 0.1)
    truth, estimates = {}, {m: {} for m in METHODS}
    for r, (cx, cy) in ((1, (2.0, 2.5)), (2, (4.0, 4.5))):
        a = 0.3 * t_gt + r
        truth[r] = Track(t_gt, np.column_stack([cx + np.cos(a), cy + np.sin(a), a + np.pi / 2]))
        t = np.arange(0.05, 21.5, 1 / 6)
        for i, m in enumerate(METHODS):
            s = np.array([0.02, 0.03, 0.02]) * (1 + i)
            cov = np.tile(np.diag(s**2), (len(t), 1, 1))
            th = np.interp(t, t_gt, np.unwrap(truth[r].pose[:, 2]))
            gt = np.column_stack([np.interp(t, t_gt, truth[r].pose[:, 0]),
                                  np.interp(t, t_gt, truth[r].pose[:, 1]), th])  # fmt: skip
            drift = np.column_stack([0.004 * t * (m == "DR"), 0 * t, 0 * t])
            estimates[m][r] = Track(t, gt + rng.normal(0, s, (len(t), 3)) + drift, cov)
    return truth, estimates


def test_errors_wrap_heading_and_interpolate_truth() -> None:
    truth = Track(np.array([0.0, 1.0]), np.array([[0.0, 0.0, 3.1], [1.0, 2.0, 3.1 + 0.2]]))
    est = Track(np.array([0.5, 2.0]), np.array([[0.6, 1.0, -3.1], [0.0, 0.0, 0.0]]))
    e = errors(est, truth)
    assert e[0] == pytest.approx([0.1, 0.0, (-3.1 - 3.2) + 2 * np.pi])
    assert np.isnan(e[1]).all()  # outside the truth's span


def test_nees_and_bounds() -> None:
    truth = Track(np.array([0.0, 1.0]), np.zeros((2, 3)))
    est = Track(np.array([0.5]), np.array([[0.1, -0.2, 0.05]]), np.diag([0.01, 0.04, 0.0025])[None])
    assert nees(est, truth) == pytest.approx([3.0])
    assert nees(est, truth, dof=2) == pytest.approx([2.0])
    assert nees_bounds(3, 10) == pytest.approx((1.68, 4.70), abs=0.01)
    assert nees_bounds(2, 1) == pytest.approx((0.05, 7.38), abs=0.01)


def _png(path) -> None:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 20_000


def test_figures_have_one_panel_per_robot_or_axis(tmp_path) -> None:
    truth, estimates = _run()
    lm = [(1.0, 1.0), (5.0, 1.2), (4.9, 6.0), (1.1, 5.9)]
    fig = plot_trajectories(
        tmp_path / "traj.png", truth, estimates, landmarks=lm,
        obstacles=[(3.0, 3.5, 1.4, 0.3)], events={1: np.array([3.0, 7.5]), 2: np.array([3.0])},
    )  # fmt: skip
    assert len(fig.axes) == 2
    assert [ax.get_title() for ax in fig.axes] == ["Robot 1", "Robot 2"]
    # ground truth (path, start, end) + 7 methods × (path, start, end) + landmarks + events
    assert len(fig.axes[0].lines) == 3 + 3 * len(METHODS) + 2
    _png(tmp_path / "traj.png")

    fig = plot_errors(tmp_path / "err.png", 1, truth[1], {m: estimates[m][1] for m in METHODS})
    assert len(fig.axes) == 3 * len(METHODS)
    assert fig.axes[0].get_title() == "DCL"
    assert "% in ±3σ" in fig.axes[0].texts[0].get_text()
    _png(tmp_path / "err.png")

    fig = plot_nees(tmp_path / "nees.png", truth, estimates)
    assert len(fig.axes) == 2
    assert len(fig.axes[0].lines) == len(METHODS) + 2  # + χ² line + expected
    _png(tmp_path / "nees.png")


def test_error_panel_numbers_match_the_data(tmp_path) -> None:
    truth, estimates = _run()
    fig = plot_errors(tmp_path / "e.png", 2, truth[2], {"DCL": estimates["DCL"][2]})
    e = errors(estimates["DCL"][2], truth[2])
    rmse_x = np.sqrt(np.nanmean(e[:, 0] ** 2))
    assert f"RMSE {rmse_x:.3f} m" in fig.axes[0].texts[0].get_text()
    np.testing.assert_allclose(fig.axes[0].lines[0].get_ydata(), e[:, 0])


def test_save_all(tmp_path) -> None:
    truth, estimates = _run()
    paths = save_all(tmp_path / "plots", truth, estimates, landmarks=[(1.0, 1.0)])
    assert [p.name for p in paths] == [
        "trajectories.png", "errors_robot1.png", "errors_robot2.png", "nees.png",
    ]  # fmt: skip
    for p in paths:
        _png(p)


def test_legend_lists_labels_of_every_panel(tmp_path) -> None:
    truth, estimates = _run()
    est = {"DCL": estimates["DCL"]}
    fig = plot_trajectories(tmp_path / "t.png", truth, est, events={1: np.array([3.0])})
    labels = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert "mutual observation" in labels  # only robot 1 had events; legend is on robot 2's panel
    assert labels.count("DCL") == 1


def test_chi2_quantiles_are_scipy_stats_to_the_bit() -> None:
    """`metrics.chi2_ppf` replaces `scipy.stats.chi2.ppf` (a fifth of the run's start-up): the
    NEES bounds in metrics.json must not move by one bit."""
    from scipy.stats import chi2

    from dcl_hil.eval.metrics import anees_bounds, chi2_ppf

    for dof in (1, 2, 3, 6, 30, 300, 3000):
        for q in (0.025, 0.05, 0.5, 0.95, 0.975):
            assert chi2_ppf(q, dof) == chi2.ppf(q, dof), (q, dof)
    a = (1.0 - 0.95) / 2.0  # as anees_bounds computes it (not exactly 0.025)
    assert anees_bounds(3, 10) == (chi2.ppf(a, 30) / 10, chi2.ppf(1.0 - a, 30) / 10)


def test_the_run_command_loads_no_scipy_stats_or_optimize() -> None:
    """What `chi2_ppf` is for: the frame bootstrap's χ² test once imported `scipy.stats` again,
    ≈ 0.9 s of every `dcl-hil run`'s start-up; `scipy.optimize` (≈ 0.5 s, and a cold Ray
    worker's first trial) is imported only by the CI weight that needs it."""
    import subprocess
    import sys

    code = (
        "import sys, dcl_hil.cli, dcl_hil.experiment.run, dcl_hil.experiment.pipeline; "
        "print(sorted(m for m in ('scipy.stats', 'scipy.optimize') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_error_figures_drawn_again_on_one_figure_are_the_new_figures_bytes(tmp_path) -> None:
    """`save_all` draws robot 2's error figure on robot 1's (its panels and ticks are most of the
    cost): each PNG must be the same as a figure drawn new, for other data limits, and for a
    robot whose methods differ (then a new figure is made)."""
    from dcl_hil.eval.plots import plot_errors_each

    truth, every = _run()
    truth[3] = truth[1]
    estimates = {m: {**every[m], 3: every[m][1]} for m in ("DCL", "CCL")}
    for m in estimates:  # robot 2: a tenth of the errors and σ, so other limits than robot 1's
        e = estimates[m][2]
        estimates[m][2] = Track(e.t, e.pose - 0.9 * errors(e, truth[2]), e.cov / 100)
    estimates["SL"] = {1: every["SL"][1], 2: every["SL"][2]}  # robot 3: two methods only
    paths = plot_errors_each(tmp_path, truth, estimates)
    assert [p.name for p in paths] == [f"errors_robot{r}.png" for r in (1, 2, 3)]
    for r, path in zip((1, 2, 3), paths, strict=True):
        alone = tmp_path / f"alone{r}.png"
        plot_errors(alone, r, truth[r], {m: e[r] for m, e in estimates.items() if r in e})
        assert path.read_bytes() == alone.read_bytes(), r
