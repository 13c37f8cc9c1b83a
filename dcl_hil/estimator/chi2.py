"""χ² quantiles without `scipy.stats`, whose import is a fifth of `dcl-hil run`'s start-up.

Here, not in `eval`, because estimators gate with them too (the frame bootstrap's consistency
test) and the estimator imports nothing of the evaluation."""

from __future__ import annotations

from scipy.special import gammaincinv


def chi2_ppf(q: float, dof: float) -> float:
    """The χ²_dof quantile, as `scipy.stats.chi2.ppf` computes it (2·P⁻¹(dof/2, q), to the bit)."""
    return 2 * gammaincinv(dof / 2, q)
