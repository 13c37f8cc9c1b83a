"""`dcl-hil sweep`: CCL and DCL over a grid of link latency and loss, on the same recorded trials.

Each trial is recorded once through the byte path, and every grid cell replays the methods on
those same events with a link of that latency and independent loss (the rest of the scenario's
link model is kept); a trial and its replays are one task for an executor (`experiment.executor`).
With latency 0 and loss 0 the link is perfect and, for two robots with relative measurements
only, DCL and CCL agree exactly — the sweep shows where and by how much they part.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from dcl_hil.experiment.evaluate import TrialResult, evaluate
from dcl_hil.experiment.executor import Executor, InProcess
from dcl_hil.experiment.outdir import Writer
from dcl_hil.experiment.run import pooled_metrics
from dcl_hil.experiment.trial import record_trial
from dcl_hil.link import LinkConfig
from dcl_hil.node_config import observed_robots
from dcl_hil.scenario import Scenario


def cell_link(base: LinkConfig, latency: float, loss: float) -> LinkConfig:
    """The base link with this cell's latency and loss (jitter and bursts off at the origin)."""
    if latency == 0 and loss == 0:
        return LinkConfig()
    return dataclasses.replace(base, latency_s=latency, loss=loss)


def sweep_trial(
    scenario: Scenario,
    trial: int,
    seed: int | None,
    links: Sequence[LinkConfig],
    methods: Sequence[str],
    ccl_late: str,
) -> list[TrialResult]:
    """One trial recorded once and replayed over every cell's link, wherever an executor runs
    it; the results keep no samples (the pooled metrics need the estimates and the truth)."""
    record = record_trial(scenario, trial, seed)
    slim = dataclasses.replace(record, events=[], scans={}, odometry={})
    out = []
    for link in links:
        result = evaluate(record, methods, link, link_seed=record.seed, ccl_late=ccl_late)
        out.append(dataclasses.replace(result, record=slim))
    return out


def sweep(
    scenario: Scenario,
    latencies: Sequence[float],
    losses: Sequence[float],
    *,
    base: LinkConfig,
    methods: Sequence[str] = ("CCL", "DCL"),
    trials: int = 2,
    seed: int | None = None,
    progress: Callable[[], None] | None = None,
    ccl_late: str = "drop",
    executor: Executor | None = None,
) -> dict:
    """{"cells": [{latency, loss, methods: {M: {team rmse_pos, mean_nees, ...}}}], ...}.

    One task per trial on `executor` (default: this process); `progress()` once per trial."""
    scenario.trial_count(trials)
    grid = [(latency, loss) for latency in latencies for loss in losses]
    links = [cell_link(base, latency, loss) for latency, loss in grid]
    tasks = [
        (scenario, k, None if seed is None else seed + k, links, tuple(methods), ccl_late)
        for k in range(trials)
    ]
    done = None if progress is None else lambda k, result: progress()
    per_trial = (executor or InProcess()).map(sweep_trial, tasks, done)
    # the robots another robot measures: where CCL and DCL differ (the paper's robot 2)
    observed = observed_robots(scenario)
    cells = []
    for c, (latency, loss) in enumerate(grid):
        results = [cell_results[c] for cell_results in per_trial]
        per_method = {}
        for m in methods:
            pooled = pooled_metrics(results, m)
            per_method[m] = {
                "rmse_pos": pooled["team"]["rmse_pos"],
                "mean_nees": pooled["team"]["mean_nees"],
                **{f"robot{r}_rmse_pos": pooled[f"robot{r}"]["rmse_pos"] for r in observed},
                "fused_robot": sum(
                    res.runs[m].accounting.get("robot", {}).get("fused", 0) for res in results
                ),
            }
        cells.append({"latency_s": latency, "loss": loss, "methods": per_method})
    return {
        "scenario": scenario.name,
        "trials": trials,
        "methods": list(methods),
        "ccl_late": ccl_late,
        "cells": cells,
    }


def table(result: dict, markdown: bool = True) -> str:
    methods = result["methods"]
    head = (
        ["latency [s]", "loss"]
        + [f"{m} RMSE [m]" for m in methods]
        + [f"{m} NEES" for m in methods]
    )
    rows = []
    for c in result["cells"]:
        rows.append(
            [f"{c['latency_s']:g}", f"{c['loss']:g}"]
            + [f"{c['methods'][m]['rmse_pos']:.3f}" for m in methods]
            + [f"{c['methods'][m]['mean_nees']:.2f}" for m in methods]
        )
    if not markdown:
        widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
        fmt = "  ".join(f"{{:>{w}}}" for w in widths)
        return "\n".join([fmt.format(*head)] + [fmt.format(*r) for r in rows])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def plot(result: dict, path: Path) -> Path:
    """RMSE and NEES per cell: one line per (method, loss) over latency."""
    fig, (ax_rmse, ax_nees) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    latencies = sorted({c["latency_s"] for c in result["cells"]})
    for m in result["methods"]:
        for loss in sorted({c["loss"] for c in result["cells"]}):
            cells = sorted(
                (c for c in result["cells"] if c["loss"] == loss), key=lambda c: c["latency_s"]
            )
            label = f"{m}, loss {loss:g}"
            style = "-" if m.startswith("DCL") else "--"
            ax_rmse.plot(
                latencies,
                [c["methods"][m]["rmse_pos"] for c in cells],
                style,
                marker="o",
                label=label,
            )
            ax_nees.plot(
                latencies,
                [c["methods"][m]["mean_nees"] for c in cells],
                style,
                marker="o",
                label=label,
            )
    ax_rmse.set(xlabel="link latency [s]", ylabel="team position RMSE [m]", title="Accuracy")
    ax_nees.axhline(3.0, color="k", lw=0.8, ls=":", label="expected NEES (3)")
    ax_nees.set(xlabel="link latency [s]", ylabel="mean pose NEES", title="Consistency")
    ax_nees.legend(fontsize=7)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def output_writers(result: dict) -> list[Writer]:
    """sweep.json, sweep.md and sweep.png, for `outdir.StagedOutput.commit`."""
    text = json.dumps(result, indent=2, sort_keys=True) + "\n"
    return [
        ("sweep.json", lambda d: (d / "sweep.json").write_text(text)),
        ("sweep.md", lambda d: (d / "sweep.md").write_text(table(result) + "\n")),
        ("sweep.png", lambda d: plot(result, d / "sweep.png")),
    ]
