"""Table I printer: paper numbers exact from the .tex, cells, consistency, link, markdown."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dcl_hil.eval.errors import OutputExistsError
from dcl_hil.eval.paper import PAPER_TABLE_I, TABLE_I_METHODS, TABLE_I_METRICS
from dcl_hil.eval.report import (
    claims,
    comm_section,
    consistency,
    link_figures,
    ordered_methods,
    report_markdown,
    report_text,
    table_i,
    write_table_md,
)

TEX = Path("/work/shared/paper/decentralized_cooperative_localization.tex")
KEYS = ("rmse_x", "rmse_y", "var_x", "var_y", "max_err_x", "max_err_y", "rmse_pos", "rmse_theta",
        "mean_nees", "nees_in_bounds")  # fmt: skip


def _metrics() -> dict:
    methods = {}
    for i, m in enumerate(["NAIVE", "SL", "DR", "CCL", "DCL-LM", "DCL", "CCL-LM"]):
        methods[m] = {
            r: {k: 0.01 * (i + 1) + 0.001 * j + (0.1 if r == "robot2" else 0.0)
                for j, k in enumerate(KEYS)}
            for r in ("robot1", "robot2", "team")
        }  # fmt: skip
        for r in methods[m]:
            methods[m][r]["nees_in_bounds"] = 0.9
    del methods["SL"]["robot2"]["var_y"]
    link = {"offered_msgs": 40, "delivered_msgs": 36, "offered_bytes": 1200,
            "dropped_msgs": {"loss": 3, "burst": 1, "outage": 0, "queue_full": 0}}  # fmt: skip
    comm = {
        "duration_s": 20.0,
        "methods": {"DCL": link, "CCL": {**link, "offered_bytes": 6000}},
        "broadcast": {"robots": 2, "rate_hz": 6.0, "message_bytes": 114},
    }
    return {"methods": methods, "comm": comm}


@pytest.mark.skipif(not TEX.exists(), reason="the paper's .tex is not on this machine")
def test_paper_values_match_the_tex_digit_for_digit() -> None:
    tex = TEX.read_text()
    body = tex[tex.index(r"\label{tab:performance_metrics}") : tex.index(r"\end{tabular}")]
    labels = {"RMSE X": "rmse_x", "RMSE Y": "rmse_y", "Var X": "var_x", "Var Y": "var_y",
              "Max Err X": "max_err_x", "Max Err Y": "max_err_y"}  # fmt: skip
    robot, seen = None, 0
    for line in body.splitlines():
        if m := re.search(r"Robot (\d)", line):
            robot = f"robot{m.group(1)}"
        m = re.match(
            r"\s*& (RMSE X|RMSE Y|Var X|Var Y|Max Err X|Max Err Y) \(m.*?\) (.*)\\\\", line
        )
        if m:
            values = [float(v) for v in re.findall(r"\d+\.\d+", m.group(2))]
            expect = [PAPER_TABLE_I[robot][meth][labels[m.group(1)]] for meth in TABLE_I_METHODS]
            assert values == expect, (robot, m.group(1))
            seen += 1
    assert seen == 12


def test_table_i_cells_order_and_missing_values() -> None:
    metrics = _metrics()
    assert ordered_methods(metrics) == ["DCL", "DCL-LM", "CCL", "DR", "CCL-LM", "SL", "NAIVE"]
    text = table_i(metrics)
    lines = text.splitlines()
    assert len(lines) == 2 + 2 * len(TABLE_I_METRICS)
    assert lines[0].split()[2:] == ordered_methods(metrics)
    row = next(ln for ln in lines if ln.startswith("Robot 1") and "RMSE X" in ln)
    dcl = metrics["methods"]["DCL"]["robot1"]["rmse_x"]
    assert f"{dcl:.3f} (0.037)" in row  # ours, then the paper's
    row = next(ln for ln in lines if ln.startswith("Robot 2") and "Var Y" in ln)
    assert "(0.3050)" in row  # DR, 4 digits like the paper
    assert "—" in row  # SL robot 2 var_y missing
    assert "NAIVE" not in row and "(" not in row.split()[-1]  # no paper value for NAIVE


def test_consistency_and_link_figures() -> None:
    metrics = _metrics()
    cons = consistency(metrics)
    assert "90.0 %" in cons
    assert len(cons.splitlines()) == 2 + 7 * 3  # 7 methods × (robot1, robot2, team)
    link = link_figures(metrics)
    dcl = next(ln for ln in link.splitlines() if ln.startswith("DCL "))
    # 1200 B / 20 s = 60 B/s against 2 × 6 Hz × 114 B = 1368 B/s → 95.6 % less.
    assert dcl.split()[1:6] == ["40", "36", "4", "1200", "60.0"]
    assert "95.6 %" in dcl
    ccl = next(ln for ln in link.splitlines() if ln.startswith("CCL "))
    assert "78.1 %" in ccl
    assert "1368.0 B/s" in link
    assert link_figures({"methods": {}}) == "(no link figures in metrics['comm'])"


def test_claims_compare_like_with_like() -> None:
    metrics = _metrics()
    c = claims(metrics)
    m = metrics["methods"]

    def mean(meth: str) -> float:
        return sum(m[meth][r][k] for r in ("robot1", "robot2") for k in ("rmse_x", "rmse_y")) / 4

    assert f"ours {100 * (1 - mean('DCL') / mean('CCL')):.1f} %" in c
    assert "paper claims 34 % (its Table I implies 28.9 %)" in c
    assert "paper claims 56 % (its Table I implies 52.5 %)" in c


def test_text_and_markdown_reports(tmp_path) -> None:
    metrics = _metrics()
    text = report_text(metrics)
    for title in ("Table I", "Consistency", "Link", "Claims"):
        assert title in text
    md = report_markdown(metrics)
    tables = [ln for ln in md.splitlines() if ln.startswith("|")]
    assert len(tables) > 30
    header = md.splitlines()[md.splitlines().index(tables[0])]
    n = header.count("|")
    block = []
    for ln in md.splitlines():
        if ln.startswith("|"):
            block.append(ln)
        elif block:
            assert len({b.count("|") for b in block}) == 1
            block = []
    assert n == 2 + 1 + 7  # Robot, Metric and 7 methods
    path = write_table_md(tmp_path / "table.md", metrics)
    assert path.read_text() == md
    with pytest.raises(OutputExistsError):
        write_table_md(path, metrics)


def test_comm_section_from_link_stats() -> None:
    from dcl_hil.link import InMemoryLink

    link = InMemoryLink({"loss": 0.5}, seed=1)
    for k in range(100):
        link.send(1, 2, bytes(232), k * 0.2)
    link.deliver(100.0)
    comm = comm_section({"DCL": link.stats}, 20.0, broadcast_robots=2, broadcast_rate_hz=6.0,
                        broadcast_message_bytes=114)  # fmt: skip
    metrics = {"methods": {}, "comm": comm}
    row = next(ln for ln in link_figures(metrics).splitlines() if ln.startswith("DCL "))
    s = link.stats.total()
    assert row.split()[1:6] == [
        "100", str(s.delivered_msgs), str(100 - s.delivered_msgs), "23200", "1160.0",
    ]  # fmt: skip
    assert f"{100 * (1 - 1160 / 1368):.1f} %" in row
