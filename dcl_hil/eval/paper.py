"""The paper's published numbers, in one place, with their source.

Source: `decentralized_cooperative_localization.tex`, Table I (`\\label{tab:performance_metrics}`,
"Performance metrics averaged over 10 experimental trials"), copied digit for digit; the test
`tests/test_eval_report.py` re-reads the table from the .tex and compares. Headline claims: the
abstract (34 % and 56 % RMSE reduction over CCL) and the introduction (65 % bandwidth reduction).
"""

from __future__ import annotations

PAPER_SOURCE = "paper Table I (tab:performance_metrics), mean of 10 experimental trials"
TABLE_I_METHODS = ("DCL", "DCL-LM", "CCL", "DR")
TABLE_I_METRICS = ("rmse_x", "rmse_y", "var_x", "var_y", "max_err_x", "max_err_y")

# robot → metric → (DCL, DCL-LM, CCL, DR)
_ROWS: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "robot1": {
        "rmse_x": (0.037, 0.025, 0.056, 0.152),
        "rmse_y": (0.053, 0.031, 0.070, 0.181),
        "var_x": (0.0054, 0.0029, 0.0178, 0.0927),
        "var_y": (0.0149, 0.0041, 0.0349, 0.1338),
        "max_err_x": (0.087, 0.056, 0.129, 0.268),
        "max_err_y": (0.132, 0.092, 0.196, 0.528),
    },
    "robot2": {
        "rmse_x": (0.041, 0.024, 0.062, 0.125),
        "rmse_y": (0.056, 0.045, 0.075, 0.298),
        "var_x": (0.0063, 0.0026, 0.0184, 0.0885),
        "var_y": (0.0112, 0.0050, 0.0386, 0.3050),
        "max_err_x": (0.098, 0.058, 0.128, 0.253),
        "max_err_y": (0.162, 0.119, 0.201, 0.559),
    },
}

# robot → method → metric → value
PAPER_TABLE_I: dict[str, dict[str, dict[str, float]]] = {
    robot: {m: {k: rows[k][i] for k in TABLE_I_METRICS} for i, m in enumerate(TABLE_I_METHODS)}
    for robot, rows in _ROWS.items()
}

# The paper's headline claims (fractions).
PAPER_CLAIMS = {
    "dcl_rmse_reduction_vs_ccl": 0.34,  # abstract
    "dcl_lm_rmse_reduction_vs_ccl": 0.56,  # abstract
    "bandwidth_reduction": 0.65,  # introduction, vs continuous state broadcast
}
