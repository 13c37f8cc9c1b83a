"""The DCL agent's fast paths equal the numpy operations they replace, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.estimator.dcl import Factors, _without
from dcl_hil.estimator.ekf import is_pd
from dcl_hil.estimator.messages import SNAPSHOT_ROW, UPDATE_ROW


def _factors(rng, ids) -> Factors:
    f = Factors()
    f.ensure(np.asarray(ids, dtype=np.int64))
    f.stack[:] = rng.normal(size=f.stack.shape) * 10.0 ** rng.uniform(-3, 3)
    return f


@pytest.mark.parametrize("n", [1, 2, 7, 99])
def test_factor_products_equal_the_batched_matmul(n):
    """One 3×3n product = n batched 3×3 ones (the prediction's F and Λᵀ from a solve, a
    transposed view), repeated on its own output layout, after a copy, and with exclusions."""
    rng = np.random.default_rng(n)
    f = _factors(rng, range(2, n + 2))
    expected = f.stack.copy()
    for step in range(6):
        M = rng.normal(size=(3, 3))
        M = M.T if step % 2 else M
        exclude = (2, 10_000) if step == 3 else ()
        kept = expected[0].copy()
        expected = np.matmul(M, expected)
        if exclude:
            expected[0] = kept
        f.left_multiply(M, exclude)
        assert np.array_equal(f.stack, expected)
        if step == 4:
            f = f.copy()


def test_factor_slots_and_copies_stay_independent():
    rng = np.random.default_rng(1)
    f = _factors(rng, [5, 65533, 2])
    assert f.positions(np.array([2, 3, 5, 65533, 65535])).tolist() == [2, -1, 0, 1, -1]
    g = f.copy()
    g.ensure(np.array([3, 70]))
    g.stack[0] = 0.0
    g.ver += 1
    assert f.positions(np.array([3, 70])).tolist() == [-1, -1] and 3 not in f
    assert g.positions(np.array([3, 70, 2])).tolist() == [3, 4, 2]
    assert f.ver.tolist() == [0, 0, 0] and np.any(f.stack[0] != 0.0)
    assert f.arr.tolist() == [5, 65533, 2] and g.arr.tolist() == [5, 65533, 2, 3, 70]


@pytest.mark.parametrize("dtype", [SNAPSHOT_ROW, UPDATE_ROW])
def test_without_cuts_one_row(dtype):
    rng = np.random.default_rng(2)
    rows = np.zeros(5, dtype)
    rows["id"] = [7, 3, 9, 1, 4]
    for name in dtype.names[1:]:
        rows[name] = rng.integers(0, 200, size=rows[name].shape)
    for slot in range(5):
        assert _without(rows, slot).tobytes() == np.delete(rows, slot).tobytes()
    assert _without(rows, None) is rows


def _numpy_cholesky_pd(P: np.ndarray) -> bool:
    """What `is_pd` computed before it called LAPACK directly."""
    if not np.isfinite(P).all():
        return False
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return False
    return True


def test_pd_check_agrees_with_numpy_cholesky():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    pd = A @ A.T + 1e-3 * np.eye(6)
    singular = np.outer(A[0], A[0])
    indefinite = pd - 2.0 * np.abs(np.linalg.eigvalsh(pd)).max() * np.eye(6) * 0.5
    nan = pd.copy()
    nan[0, 5] = nan[5, 0] = np.nan
    for P in (pd, singular, indefinite, nan, np.eye(6), -np.eye(6)):
        assert is_pd(P) == _numpy_cholesky_pd(P)
    assert is_pd(pd) and not is_pd(singular) and not is_pd(nan)
