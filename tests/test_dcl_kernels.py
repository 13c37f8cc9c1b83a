"""The DCL agent's fast paths equal the numpy operations they replace, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.estimator.dcl import DCL, Agent, Factors, Pending, _without, dot
from dcl_hil.estimator.ekf import inv_sym2, is_pd, nis2, symmetrize
from dcl_hil.estimator.events import FilterConfig, RobotObservation
from dcl_hil.estimator.link import DirectLink
from dcl_hil.estimator.messages import (
    SNAPSHOT_ROW,
    UPDATE_ROW,
    BeliefSnapshot,
    FactorSnapshot,
    ThirdPartyUpdate,
    decode,
    tri,
    untri,
)
from dcl_hil.estimator.models import innovation, relative_model, wrap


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


def test_dot_is_the_matmul_of_every_joint_product():
    """`dcl.dot` (np.dot) gives @'s bits on the joint update's shapes and layouts: 6×6·(2×6)ᵀ,
    2×6·6×2, 6×2·2×2, 6×2·2×6, (6×6·6×6)·(6×6)ᵀ, (6×2·2×2)·(6×2)ᵀ, 6×2·2, 3×3·(3×3)ᵀ, 3×3·3×3M."""
    rng = np.random.default_rng(4)
    for _ in range(300):
        scale = 10.0 ** rng.uniform(-6, 6)
        P, T = rng.normal(size=(6, 6)) * scale, rng.normal(size=(6, 6))
        H, K = rng.normal(size=(2, 6)), rng.normal(size=(6, 2)) * scale
        S, r = rng.normal(size=(2, 2)), rng.normal(size=2)
        s, s_t = rng.normal(size=(3, 3)), rng.normal(size=9).reshape(3, 3).T
        wide = rng.normal(size=(7, 3, 3)).transpose(1, 0, 2).reshape(3, 21)
        assert np.array_equal(dot(P, H.T), P @ H.T)
        assert np.array_equal(dot(H, P @ H.T), H @ (P @ H.T))
        assert np.array_equal(dot(K, S), K @ S) and np.array_equal(dot(K, H), K @ H)
        assert np.array_equal(dot(dot(T, P), T.T), T @ P @ T.T)
        assert np.array_equal(dot(dot(K, S), K.T), K @ S @ K.T)
        assert np.array_equal(dot(K, r), K @ r) and np.array_equal(dot(s, s_t), s @ s_t)
        assert np.array_equal(dot(s, wide), s @ wide)


def _matrix_joint(i: Agent, msg, z: np.ndarray, R: np.ndarray):
    """The joint update as `DCL._joint` wrote it in matrices before it went to floats:
    (x_i⁺, Σ_ii⁺, σ_ij⁺, x_j⁺, Σ_jj⁺ upper triangle, T)."""
    xj, Pjj = np.array(msg.x), untri(msg.P)
    z_hat, H1, H2 = relative_model(i.x, xj)
    H = np.hstack([H1, H2])
    r = innovation(z, z_hat)
    Pij = i.sigma.get(msg.src) @ np.array(msg.sigma).reshape(3, 3).T
    prior = np.block([[i.P, Pij], [Pij.T, Pjj]])
    PHt = prior @ H.T
    K = PHt @ inv_sym2(H @ PHt + R)
    assert np.isfinite(nis2(r, inv_sym2(H @ PHt + R)))
    T = np.eye(6) - K @ H
    post = symmetrize(T @ prior @ T.T + K @ R @ K.T)
    x = np.concatenate([i.x, xj]) + K @ r
    x[2], x[5] = wrap(x[2]), wrap(x[5])
    return x[:3], post[:3, :3], post[:3, 3:], tuple(x[3:].tolist()), tri(post[3:, 3:]), T


def test_joint_update_on_floats_equals_the_matrix_form():
    """The observer's joint update (elementwise parts on Python floats, products through
    np.dot) leaves the bits the matrix formulation gives, and so does the broadcast's T."""
    rng = np.random.default_rng(5)
    for case in range(200):
        initial = {1: (np.zeros(3), np.eye(3)), 2: (np.ones(3), np.eye(3))}
        dcl = DCL(initial, 0.0, FilterConfig(gate=None), third_party="none")
        i = dcl.agents[1]
        A = rng.normal(size=(3, 3))
        i.x = rng.normal(size=3) * 5.0
        i.P = symmetrize(A @ A.T + 0.1 * np.eye(3))
        i.sigma[2] = rng.normal(size=(3, 3)) * 0.01
        B = rng.normal(size=(3, 3))
        Pjj = symmetrize(B @ B.T + 0.1 * np.eye(3))
        msg = BeliefSnapshot(2, 1, 1, 0, x=tuple((rng.normal(size=3) * 5.0).tolist()),
                             P=tri(Pjj), sigma=tuple(np.eye(3).ravel().tolist()))  # fmt: skip
        z = np.array([rng.uniform(0.5, 9.0), rng.uniform(-3.0, 3.0)])
        R = np.diag(rng.uniform(1e-4, 1e-1, 2))
        pending = Pending("observer", 2, 1, 0.0, None, z, R)
        expected = _matrix_joint(i, msg, z, R)
        sent: list[np.ndarray] = []
        dcl._notify_third_parties = lambda i, j, T, msg, now, sent=sent: sent.append(T)
        dcl.third_party = "exact" if case % 2 else "none"
        applied, xj, Pjj_tri, _ = dcl._joint(i, msg, pending, 0.0)
        assert applied
        for got, want in zip((i.x, i.P, i.sigma.get(2), xj, Pjj_tri), expected, strict=False):
            assert np.array_equal(np.asarray(got), np.asarray(want))
        if sent:
            assert np.array_equal(sent[0], expected[5])


def _broadcast_rows(i_factors: Factors, theirs: np.ndarray, js: int) -> bytes:
    """The broadcast's rows built the general way (a row per slot, j's rows scattered in,
    j's slot cut out)."""
    f = i_factors
    slots_j = f.positions(theirs["id"])
    rows = np.zeros(len(f.arr), UPDATE_ROW)
    rows["id"], rows["ver_i"], rows["s_i"] = f.arr, f.ver, f.stack
    rows["ver_j"][slots_j], rows["s_j"][slots_j] = theirs["ver"], theirs["sigma"]
    rows["flags"][slots_j] = theirs["flags"]
    return np.delete(rows, js).tobytes()


@pytest.mark.parametrize("js", [0, 3, 6])
def test_broadcast_rows_in_slices_equal_the_scatter(js):
    """When j's rows are i's other slots in order the broadcast is built from two slices
    around j's slot: the same bytes as the scatter, and no partner reported new."""
    rng = np.random.default_rng(js)
    ids = [5, 9, 2, 30, 7, 11, 4]
    dcl = DCL({1: (np.zeros(3), np.eye(3))}, 0.0, link=DirectLink(), local={1})
    i = dcl.agents[1]
    i.sigma.ensure(np.array(ids))
    i.sigma.stack[:] = rng.normal(size=i.sigma.stack.shape)
    i.sigma.ver[:] = rng.integers(0, 9, len(ids))
    j = ids[js]
    theirs = np.zeros(len(ids) - 1, SNAPSHOT_ROW)
    theirs["id"] = [k for k in ids if k != j]
    theirs["ver"], theirs["flags"] = (
        rng.integers(0, 9, len(theirs)),
        rng.integers(0, 2, len(theirs)),
    )
    theirs["sigma"] = rng.normal(size=(len(theirs), 3, 3))
    theirs = np.frombuffer(theirs.tobytes(), SNAPSHOT_ROW)  # packed, as decoded
    expected = _broadcast_rows(i.sigma.copy(), theirs, js)
    msg = FactorSnapshot(j, 1, 1, 0, version=0, rows=theirs)
    new = dcl._notify_third_parties(i, j, np.eye(6), msg, 0.0)
    sent = decode(dcl.link.deliver(0.0)[0][3])
    assert sent.rows.tobytes() == expected and len(new) == 0
    assert np.array_equal(i.sigma.stack, np.broadcast_to(np.eye(3), i.sigma.stack.shape))


def test_own_broadcast_is_taken_without_decoding(monkeypatch):
    """A node hosting the whole team gets its own ThirdPartyUpdate back: it takes the message
    it sent (the same bytes) without decoding it, with the result a decoded copy gives."""
    from dcl_hil.estimator import dcl as module

    real = module.decode

    def run(copy_bytes: bool):
        link = DirectLink()
        if copy_bytes:  # a link that hands over equal bytes, not the sent object
            send = link.send
            link.send = lambda src, dst, payload, t: send(src, dst, bytes(bytearray(payload)), t)
        team = DCL({r: (np.array([2.0 * r, r % 2, 0.1 * r]), 0.01 * np.eye(3)) for r in (1, 2, 3)},
                   0.0, FilterConfig(gate=None), link=link)  # fmt: skip
        decoded = []
        monkeypatch.setattr(module, "decode", lambda data: decoded.append(data[1]) or real(data))
        R = np.diag([0.05**2, 0.02**2])
        for k, (a, b) in enumerate([(1, 2), (1, 3), (2, 3), (3, 1)]):
            team.process(RobotObservation(a, b, 0.1 * (k + 1), 3.0, 0.2, R))
        return team, decoded

    fast, decoded = run(copy_bytes=False)
    slow, decoded_copy = run(copy_bytes=True)
    assert ThirdPartyUpdate.TYPE in decoded_copy and ThirdPartyUpdate.TYPE not in decoded
    assert fast.comm == slow.comm and fast.comm["exchanges"] == 4
    for r in (1, 2, 3):
        a, b = fast.agents[r], slow.agents[r]
        assert np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)
        assert np.array_equal(a.sigma.stack, b.sigma.stack) and np.array_equal(
            a.sigma.ver, b.sigma.ver
        )
