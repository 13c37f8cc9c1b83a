"""The Table I printout: our figures beside the paper's, then consistency and link load.

Input is the metrics JSON of the estimator issue::

    {"methods": {"DCL": {"robot1": {"rmse_x", "rmse_y", "var_x", "var_y", "max_err_x",
                                    "max_err_y", "rmse_pos", "rmse_theta", "mean_nees",
                                    "nees_in_bounds"}, ..., "team": {...}}, ...},
     "comm": {...}}

`nees_in_bounds` is a fraction in [0, 1]. `comm` is read as::

    {"duration_s": 21.6,                                   # trial length the bytes were sent over
     "methods": {"DCL": <LinkStats.as_dict()>, "CCL": ...}, # offered/delivered msgs and bytes
     "broadcast": {"robots": 2, "rate_hz": 6.0, "message_bytes": 114}}  # continuous-broadcast
                                                            # baseline (x, P full + header)

Missing figures print as "—". Cells read "ours (paper)" where the paper has a value.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dcl_hil.eval.errors import OutputExistsError
from dcl_hil.eval.paper import PAPER_CLAIMS, PAPER_SOURCE, PAPER_TABLE_I, TABLE_I_METRICS

METHOD_ORDER = ("DCL", "DCL-LM", "CCL", "DR", "CCL-LM", "SL", "NAIVE")
LABELS = {
    "rmse_x": "RMSE X (m)",
    "rmse_y": "RMSE Y (m)",
    "var_x": "Var X (m²)",
    "var_y": "Var Y (m²)",
    "max_err_x": "Max Err X (m)",
    "max_err_y": "Max Err Y (m)",
}
DIGITS = {"var_x": 4, "var_y": 4}
NOTES = (
    "Var is our sample variance of the error. The paper's Var exceeds RMSE² (robot 1 DCL: "
    "0.0054 > 0.037² = 0.0014), so it cannot be an error variance (estimation.md §7.1).",
    "Only robot 1 carries the lidar: SL for robot 2 is its dead reckoning.",
)
PAPER_SCENARIO = "paper-experiment"  # the experiment the paper's Table I reports
TEAM_NOTES = (
    "Var is our sample variance of the error (estimation.md §7.1).",
    "Every robot carries a lidar and a target; a robot detection is told apart from the other "
    "robots by gating on their predicted positions. The team row pools every robot's errors.",
)


def compares_paper(metrics: Mapping[str, Any]) -> bool:
    """Whether these are the paper's experiment (Table I's values and claims apply)."""
    return metrics.get("scenario", PAPER_SCENARIO) == PAPER_SCENARIO


def ordered_methods(metrics: Mapping[str, Any]) -> list[str]:
    """Table I's methods first (DCL, DCL-LM, CCL, DR), then the others present."""
    present = list(metrics.get("methods", {}))
    known = [m for m in METHOD_ORDER if m in present]
    return known + sorted(m for m in present if m not in METHOD_ORDER)


def robots(metrics: Mapping[str, Any]) -> list[str]:
    names = {r for m in metrics.get("methods", {}).values() for r in m if r.startswith("robot")}
    return sorted(names, key=lambda r: int(r[5:]) if r[5:].isdigit() else math.inf)


def _get(metrics: Mapping[str, Any], method: str, robot: str, key: str) -> float | None:
    v = metrics.get("methods", {}).get(method, {}).get(robot, {}).get(key)
    return None if v is None else float(v)


def _fmt(v: float | None, digits: int = 3) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def _render(headers: list[str], rows: list[list[str]], markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    lines = [headers, ["-" * w for w in widths], *rows]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in lines
    )


def table_i(metrics: Mapping[str, Any], markdown: bool = False) -> str:
    """Per robot: Table I's six rows for every method, 'ours (paper)'; for another scenario
    ours only, per robot and for the team."""
    methods = ordered_methods(metrics)
    headers = ["Robot", "Metric", *methods]
    rows = []
    paper = compares_paper(metrics)
    for robot in robots(metrics) if paper else [*robots(metrics), "team"]:
        for key in TABLE_I_METRICS:
            d = DIGITS.get(key, 3)
            row = [robot.replace("robot", "Robot "), LABELS[key]]
            for m in methods:
                cell = _fmt(_get(metrics, m, robot, key), d)
                value = PAPER_TABLE_I.get(robot, {}).get(m, {}).get(key) if paper else None
                row.append(cell if value is None else f"{cell} ({value:.{d}f})")
            rows.append(row)
    return _render(headers, rows, markdown)


def consistency(metrics: Mapping[str, Any], markdown: bool = False) -> str:
    """Position and heading RMSE, mean NEES and the fraction of epochs inside the χ² bound."""
    headers = ["Method", "Robot", "RMSE pos (m)", "RMSE θ (rad)", "mean NEES", "NEES in bounds"]
    rows = []
    for m in ordered_methods(metrics):
        for robot in [*robots(metrics), "team"]:
            if robot not in metrics["methods"][m]:
                continue
            inb = _get(metrics, m, robot, "nees_in_bounds")
            rows.append([
                m,
                robot,
                _fmt(_get(metrics, m, robot, "rmse_pos")),
                _fmt(_get(metrics, m, robot, "rmse_theta")),
                _fmt(_get(metrics, m, robot, "mean_nees"), 2),
                "—" if inb is None else f"{100 * inb:.1f} %",
            ])  # fmt: skip
    return _render(headers, rows, markdown)


def _comm_methods(comm: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    if "methods" in comm:
        return dict(comm["methods"])
    return {k: v for k, v in comm.items() if isinstance(v, Mapping) and "offered_bytes" in v}


def comm_section(
    link_stats: Mapping[str, Any],
    duration_s: float,
    *,
    broadcast_robots: int,
    broadcast_rate_hz: float,
    broadcast_message_bytes: int,
) -> dict[str, Any]:
    """Build metrics['comm'] from each method's link counters (`LinkStats` or its `as_dict()`);
    the baseline is every robot broadcasting (x, P) of `broadcast_message_bytes` at the rate."""
    return {
        "duration_s": float(duration_s),
        "methods": {
            m: s.as_dict() if hasattr(s, "as_dict") else dict(s) for m, s in link_stats.items()
        },
        "broadcast": {
            "robots": int(broadcast_robots),
            "rate_hz": float(broadcast_rate_hz),
            "message_bytes": int(broadcast_message_bytes),
        },
    }


def broadcast_rate(comm: Mapping[str, Any]) -> float | None:
    """Bytes/s of the continuous-broadcast baseline: robots × rate × message size."""
    b = comm.get("broadcast")
    if not b:
        return None
    return float(b["robots"]) * float(b["rate_hz"]) * float(b["message_bytes"])


def link_figures(metrics: Mapping[str, Any], markdown: bool = False) -> str:
    """Messages and bytes per method on the link, bytes/s, and the reduction vs broadcast."""
    comm = metrics.get("comm") or {}
    per = _comm_methods(comm)
    duration = comm.get("duration_s")
    bc = broadcast_rate(comm)
    headers = ["Method", "msgs sent", "msgs delivered", "msgs dropped", "bytes sent", "bytes/s",
               "reduction vs broadcast"]  # fmt: skip
    rows = []
    for m in [x for x in ordered_methods(metrics) if x in per] + sorted(
        set(per) - set(metrics.get("methods", {}))
    ):
        s = per[m]
        dropped = s.get("dropped_msgs", {})
        n_drop = sum(dropped.values()) if isinstance(dropped, Mapping) else dropped
        rate = s["offered_bytes"] / duration if duration else None
        red = None if rate is None or not bc else 1.0 - rate / bc
        rows.append([
            m,
            str(s.get("offered_msgs", "—")),
            str(s.get("delivered_msgs", "—")),
            str(n_drop),
            str(s.get("offered_bytes", "—")),
            _fmt(rate, 1),
            "—" if red is None else f"{100 * red:.1f} %",
        ])  # fmt: skip
    if not rows:
        return "(no link figures in metrics['comm'])"
    out = _render(headers, rows, markdown)
    if bc:
        b = comm["broadcast"]
        out += (
            f"\nBroadcast baseline: {b['robots']} robots × {b['rate_hz']} Hz × "
            f"{b['message_bytes']} B = {bc:.1f} B/s; reduction = 1 − bytes/s ÷ that "
            "(estimation.md §7.5)."
        )
    return out


def _mean_axis_rmse(table: Mapping[str, Mapping[str, Mapping[str, float]]], method: str):
    vals = [
        table[r][method][k]
        for r in table
        if method in table[r]
        for k in ("rmse_x", "rmse_y")
        if table[r][method].get(k) is not None
    ]
    return sum(vals) / len(vals) if vals else None


def claims(metrics: Mapping[str, Any]) -> str:
    """RMSE reduction over CCL (mean of per-robot RMSE X and Y), ours vs the paper's."""
    by_method = metrics.get("methods", {})
    ours = {r: {m: v[r] for m, v in by_method.items() if r in v} for r in robots(metrics)}
    lines = []
    for method, claim in (
        ("DCL", "dcl_rmse_reduction_vs_ccl"),
        ("DCL-LM", "dcl_lm_rmse_reduction_vs_ccl"),
    ):
        paper_table = 1 - _mean_axis_rmse(PAPER_TABLE_I, method) / _mean_axis_rmse(
            PAPER_TABLE_I, "CCL"
        )
        a, c = _mean_axis_rmse(ours, method), _mean_axis_rmse(ours, "CCL")
        us = "—" if a is None or not c else f"{100 * (1 - a / c):.1f} %"
        lines.append(
            f"{method} RMSE reduction vs CCL: ours {us}; paper claims "
            f"{100 * PAPER_CLAIMS[claim]:.0f} % (its Table I implies {100 * paper_table:.1f} %)"
        )
    return "\n".join(lines)


def unknown_frames(metrics: Mapping[str, Any], markdown: bool = False) -> str:
    """Unknown-frames rows beside the known method over the same epochs, and why trials never
    aligned."""
    section = metrics["unknown_frames"]
    headers = [
        "Method", "aligned trials", "time to alignment mean / max (s)",
        "RMSE pos after (m)", "NEES after", "known, same epochs: RMSE (m)", "NEES",
    ]  # fmt: skip
    rows, never = [], []
    for m, s in section.items():
        if not isinstance(s, Mapping):
            continue
        ours, known, t = s["after_alignment"], s["known_same_epochs"], s["time_to_alignment_s"]
        rows.append([
            f"{m} (unknown frames)",
            f"{s['aligned_trials']} / {s['trials']}",
            f"{_fmt(t['mean'], 2)} / {_fmt(t['max'], 2)}",
            _fmt(None if ours is None else ours["team"]["rmse_pos"]),
            _fmt(None if ours is None else ours["team"]["mean_nees"], 2),
            _fmt(None if known is None else known["team"]["rmse_pos"]),
            _fmt(None if known is None else known["team"]["mean_nees"], 2),
        ])  # fmt: skip
        never += [f"{m}: trial {n['trial']} robot {n['robot']} never aligned: {n['why']}"
                  for n in s["never_aligned"]]  # fmt: skip
    return "\n\n".join([_render(headers, rows, markdown), *(["\n".join(never)] if never else [])])


def report_text(metrics: Mapping[str, Any]) -> str:
    """The full printout as plain text (what `dcl-hil run` prints)."""
    return _report(metrics, markdown=False)


def report_markdown(metrics: Mapping[str, Any]) -> str:
    """The same as markdown (`table.md`)."""
    return _report(metrics, markdown=True)


def _report(metrics: Mapping[str, Any], markdown: bool) -> str:
    h = (lambda s: f"## {s}") if markdown else (lambda s: f"{s}\n{'=' * len(s)}")
    paper = compares_paper(metrics)
    notes = [
        f"- {n}" if markdown else textwrap.fill(n, 100, initial_indent="* ", subsequent_indent="  ")
        for n in (NOTES if paper else TEAM_NOTES)
    ]
    head = [h("Table I: ours (paper)"), f"Paper values in parentheses: {PAPER_SOURCE}."]
    if not paper:
        head = [h(f"Accuracy: {metrics['scenario']}, every robot and the team")]
    parts = [
        *head,
        table_i(metrics, markdown),
        "\n".join(notes),
        h("Consistency"),
        "NEES of the pose (n = 3); in bounds = fraction of epochs with NEES ≤ χ²₃(0.95) = 7.81.",
        consistency(metrics, markdown),
        h("Link"),
        link_figures(metrics, markdown),
    ]
    if paper:
        parts += [h("Claims"), claims(metrics)]
    if "unknown_frames" in metrics:
        parts += [
            h("Unknown initial frames"),
            metrics["unknown_frames"]["scoring"],
            unknown_frames(metrics, markdown),
        ]
    return "\n\n".join(parts) + "\n"


def write_table_md(path: str | Path, metrics: Mapping[str, Any]) -> Path:
    path = Path(path)
    try:
        with path.open("x", encoding="utf-8") as f:
            f.write(report_markdown(metrics))
    except FileExistsError as exc:
        raise OutputExistsError(f"{path}: exists already; reports are never overwritten") from exc
    return path
