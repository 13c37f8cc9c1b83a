"""DCL with three or more robots meeting in loops (issue 13 §2).

Luft's step 4 (estimation.md §2.1) approximates the third-party cross-covariances and leaves
the correlations a joint update creates between one participant and the other's partners
unrepresented; in a loop the next exchange fuses them as independent and NEES grows without
bound. `third_party="exact"` (the default) sends each third party the Schmidt rows instead.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from dcl_hil.estimator import create
from dcl_hil.estimator.events import RobotObservation
from dcl_hil.estimator.link import DirectLink
from dcl_hil.estimator.messages import ThirdPartyUpdate
from dcl_hil.eval.metrics import anees_bounds, errors, nees
from dcl_hil.eval.replay import replay
from dcl_hil.link import InMemoryLink, LinkConfig
from tests.estimator_sim import simulate
from tests.test_estimator_exactness import DT, config, max_diff, run_all

RING = [(1, 2), (2, 3), (3, 1)]


def ring(k: int) -> list:
    """Relative-only loop: one encounter every other step, around the ring 1→2→3→1."""
    return [RING[(k // 2) % 3]] if k % 2 == 0 else []


def anees_last_quarter(name: str, runs: int, steps: int, **options) -> float:
    cfg = config(gate=None)
    out = []
    for seed in range(runs):
        sim = simulate(np.random.default_rng(100 + seed), 3, steps, DT, cfg, ring)
        m = create(name, sim.initial, 0.0, cfg, **options)
        est = replay(m, sim.events, sim.times)
        eps = np.mean([nees(errors(est[r][0], sim.truth[r]), est[r][1]) for r in m.robots], axis=0)
        out.append(eps[-steps // 4 :])
    return float(np.mean(out))


def test_loops_three_robots_relative_only_nees_stays_inside_bounds():
    """Old DCL (Luft's approximation): ANEES over the last quarter ≈ 5.7 against CCL's ≈ 2.9,
    and it keeps growing with the length of the run."""
    runs, steps = 8, 400
    lo, hi = anees_bounds(3, runs * steps // 4)
    result = {
        "CCL": anees_last_quarter("CCL", runs, steps),
        "DCL": anees_last_quarter("DCL", runs, steps),
        "DCL luft": anees_last_quarter("DCL", runs, steps, third_party="luft"),
    }
    print("ANEES, last quarter, 3-robot ring:", result, "single-run-step bounds", (lo, hi))
    assert result["DCL"] <= 1.3 * result["CCL"]  # the CCL's own linearization drift, not more
    assert result["DCL"] < 4.0
    assert result["DCL luft"] > 4.5  # the approximation is still selectable, and still wrong


@pytest.mark.parametrize(
    "schedule",
    [
        {3: [(1, 2)], 6: [(2, 3)], 9: [(1, 3)]},  # the loop: 3 got 1's information through 2
        {3: [(1, 2)], 6: [(2, 3)], 9: [(1, 2)], 12: [(2, 3)]},  # repeated encounters
    ],
)
def test_loops_dcl_equals_schmidt_ccl(schedule):
    """Beliefs and every cross-covariance equal the Schmidt-CCL oracle (Luft: off by ~1e-2)."""
    cfg = config()
    sim = simulate(np.random.default_rng(9), 3, 15, DT, cfg, lambda k: schedule.get(k, []))
    m = run_all(["DCL", "SCHMIDT-CCL"], sim, cfg)
    assert max_diff(m["DCL"], m["SCHMIDT-CCL"], (1, 2, 3)) < 1e-9
    for a, b in [(1, 2), (1, 3), (2, 3)]:
        np.testing.assert_allclose(
            m["DCL"].cross_covariance(a, b), m["SCHMIDT-CCL"].covariance(a, b), atol=1e-12, rtol=0
        )
    luft = run_all(["DCL"], sim, cfg, DCL={"third_party": "luft"})["DCL"]
    assert max_diff(luft, m["SCHMIDT-CCL"], (1, 2, 3)) > 1e-6


def test_five_robots_with_landmarks_equal_schmidt_and_count_the_extra_messages():
    pairs = [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1), (3, 1), (2, 4)]
    cfg = config()
    sim = simulate(np.random.default_rng(9), 5, 60, DT, cfg,
                   lambda k: [pairs[k % 7], pairs[(3 * k + 1) % 7][::-1]],
                   landmark_robots=(1,))  # fmt: skip
    m = run_all(["DCL-LM", "SCHMIDT-CCL"], sim, cfg, **{"SCHMIDT-CCL": {"use_landmarks": True}})
    assert max_diff(m["DCL-LM"], m["SCHMIDT-CCL"], range(1, 6)) < 1e-9
    comm = m["DCL-LM"].comm_stats()
    assert comm["bytes_ThirdPartyUpdate"] > 0 and comm["bytes_FactorSnapshot"] > 0
    assert comm["conflicts"] == comm["gaps"] == comm["tainted"] == comm["ci"] == 0
    # one broadcast per exchange, whatever the team: notice, snapshot, reply, rows
    measured = sum(isinstance(ev, RobotObservation) for ev in sim.events)
    assert comm["messages"] <= 4 * measured


def test_unknown_third_party_mode_is_a_config_error():
    from dcl_hil.errors import ConfigError

    with pytest.raises(ConfigError, match="third_party"):
        create("DCL", {1: (np.zeros(3), np.eye(3))}, 0.0, config(), third_party="tree")


def test_a_lost_third_party_update_is_detected_and_both_pairs_fall_back_to_ci():
    """(1,2), then (2,3) whose broadcast to robot 1 is lost, then (1,3): robot 3's pair version
    with 1 is ahead of robot 1's, so 1 fuses with CI instead of trusting Σ_13 = 0, and robot 2
    sees 1's stale version in the rows and marks its pairs with 1 and 3 for CI too."""
    cfg = config()
    schedule = {3: [(1, 2)], 6: [(2, 3)], 9: [(1, 3)]}
    sim = simulate(np.random.default_rng(9), 3, 12, DT, cfg, lambda k: schedule.get(k, []))
    updates = []

    def first_update(src, dst, payload, t) -> bool:
        if payload[1] != ThirdPartyUpdate.TYPE:
            return False
        updates.append(src)
        return updates == [2]  # (2,3)'s, while (1,3)'s goes through

    lost = DirectLink(drop=first_update)
    m = create("DCL", sim.initial, 0.0, cfg, link=lost)
    for ev in sim.events:
        m.process(ev)
    assert lost.dropped == 1 and updates == [2, 1]
    assert m.comm["gaps"] == 2 and m.comm["ci"] == 1
    assert m.agents[2].invalid == {1, 3}
    intact = create("DCL", sim.initial, 0.0, cfg, link=DirectLink())
    for ev in sim.events:
        intact.process(ev)
    assert intact.comm["gaps"] == intact.comm["ci"] == 0


def test_nees_stays_bounded_when_the_link_loses_and_reorders_messages():
    """The 3-robot ring over a lossy, jittery, reordering link: every lost or overtaken update
    is caught by the pair versions (or the reply timeout) and that pair's next exchange uses CI:
    ANEES ≈ 1.9 (conservative). Without the versions (the previous exact mode) lost rows left
    pairs silently wrong: ANEES ≈ 6.7 on the same runs."""
    cfg = config(gate=None)
    runs, steps = 6, 300
    link = LinkConfig(loss=0.05, latency_s=0.02, jitter_s=0.05, reorder=True)
    out, comm = [], Counter()
    for seed in range(runs):
        sim = simulate(np.random.default_rng(100 + seed), 3, steps, DT, cfg, ring)
        m = create("DCL", sim.initial, 0.0, cfg, link=InMemoryLink(link, seed=seed))
        est = replay(m, sim.events, sim.times)
        eps = np.mean([nees(errors(est[r][0], sim.truth[r]), est[r][1]) for r in m.robots], axis=0)
        out.append(eps[-steps // 4 :])
        comm.update(m.comm)
    anees = float(np.mean(out))
    print("ANEES, last quarter, lossy ring:", anees, dict(comm))
    assert comm["gaps"] > 0 and comm["ci"] > 0 and comm["timeouts"] > 0
    assert anees < 4.0


def test_row_messages_round_trip_and_refuse_a_wrong_length():
    from dcl_hil.estimator import messages as m
    from dcl_hil.estimator.errors import MessageFormatError

    rng = np.random.default_rng(1)
    rows = np.zeros(3, m.UPDATE_ROW)
    rows["id"], rows["ver_i"], rows["flags"] = [4, 7, 9], [1, 2, 3], [0, m.ROW_INVALID, 0]
    rows["s_i"], rows["s_j"] = rng.normal(size=(3, 3, 3)), rng.normal(size=(3, 3, 3))
    T = tuple(rng.normal(size=36).tolist())
    update = m.ThirdPartyUpdate(1, m.BROADCAST, 5, 123, 2, T, rows)
    snap_rows = np.zeros(2, m.SNAPSHOT_ROW)
    snap_rows["id"], snap_rows["sigma"] = [3, 4], rng.normal(size=(2, 3, 3))
    snap = m.FactorSnapshot(2, 1, 5, 123, x=(1.0, 2.0, 3.0), version=7, rows=snap_rows)
    reply = m.FactorReply(1, 2, 5, 123, flags=m.APPLIED | m.NOTIFIED, rows=np.zeros(4, m.ID_ROW))
    for msg, size in [(update, 310 + 155 * 3), (snap, 169 + 79 * 2), (reply, 93 + 2 * 4)]:
        data = msg.to_bytes()
        assert len(data) == size
        back = m.decode(data)
        assert type(back) is type(msg) and back.to_bytes() == data
        with pytest.raises(MessageFormatError, match="rows"):
            m.decode(data[:-1])
    back = m.decode(update.to_bytes())
    np.testing.assert_array_equal(back.rows["s_j"], rows["s_j"])
    assert back.partner == 2 and back.gains == T and m.decode(snap.to_bytes()).version == 7
