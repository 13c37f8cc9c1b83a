"""Deployed CCL: robots stream uploads over a link to a centre with a late-data policy."""

from __future__ import annotations

import heapq
from collections import Counter

import numpy as np
import pytest

from dcl_hil.errors import ConfigError
from dcl_hil.estimator import create
from dcl_hil.estimator.events import FilterConfig, OdometryInput
from dcl_hil.estimator.messages import DetectionUpload, OdometryUpload, decode
from dcl_hil.estimator.models import ProcessNoise
from dcl_hil.link import InMemoryLink, LinkConfig
from tests.estimator_sim import simulate

CFG = FilterConfig(noise=ProcessNoise(0.02**2, 0.05**2), gate=None, input_mode="interval",
                   landmarks={10: (0.0, 5.0), 11: (6.0, -1.0)})  # fmt: skip
SCHEDULE = {0: [(1, 2)], 2: [(3, 1)], 4: [(2, 3)]}


@pytest.fixture(scope="module")
def sim():
    return simulate(np.random.default_rng(5), 3, 160, 0.125, CFG,
                    lambda k: SCHEDULE.get(k % 6, []), landmark_robots=(1, 3))  # fmt: skip


def feed(m, sim, end=2.0):
    for ev in sim.events:
        m.process(ev)
    if hasattr(m, "flush"):
        m.flush(sim.events[-1].t + end)
    return m


def reference(name, sim):
    return feed(create(name, sim.initial, 0.0, CFG), sim)


def max_diff(a, b, robots=(1, 2, 3)):
    d = 0.0
    for r in robots:
        (xa, Pa), (xb, Pb) = a.estimate(r), b.estimate(r)
        d = max(d, np.abs(xa - xb).max(), np.abs(Pa - Pb).max())
    for i in robots:
        for j in robots:
            d = max(d, np.abs(a.covariance(i, j) - b.covariance(i, j)).max())
    return d


class DelayLink:
    """A deterministic link: `delay(src, payload)` seconds per message, arrival-ordered."""

    def __init__(self, delay):
        self.delay, self.heap, self.n, self.log = delay, [], 0, []

    def send(self, src, dst, payload, t):
        arrival = t + self.delay(src, payload)
        heapq.heappush(self.heap, (arrival, self.n, src, dst, payload))
        self.n += 1

    def deliver(self, now):
        out = []
        while self.heap and self.heap[0][0] <= now:
            arrival, _, src, dst, payload = heapq.heappop(self.heap)
            out.append((arrival, src, dst, payload))
            self.log.append(decode(payload))
        return out


@pytest.mark.parametrize("late", ["drop", "reprocess"])
@pytest.mark.parametrize("name", ["CCL", "CCL-LM"])
def test_perfect_link_equals_ccl(sim, name, late):
    ref = reference(name, sim)
    m = feed(create(f"{name}-DEPLOYED", sim.initial, 0.0, CFG, link=InMemoryLink(), late=late), sim)
    assert max_diff(ref, m) < 1e-12
    assert m.accounting.as_dict() == ref.accounting.as_dict()
    # bytes from the real encoding: one upload per used event, nothing local
    used = sum(1 for ev in sim.events if not hasattr(ev, "landmark") or name == "CCL-LM")
    assert m.comm_stats()["upload_messages"] == used
    assert m.link.stats.total().offered_bytes == m.comm_stats()["upload_bytes"]


def test_centre_on_a_robot_keeps_its_own_uploads_off_the_link(sim):
    ref = reference("CCL", sim)
    m = feed(create("CCL-DEPLOYED", sim.initial, 0.0, CFG, link=InMemoryLink(), centre=1), sim)
    assert max_diff(ref, m) < 1e-12
    assert {src for src, _ in m.link.stats.directions} == {2, 3}
    assert m.comm_stats()["local_messages"] > 0


def test_reprocess_under_jittered_latency_ends_at_ccl_on_the_same_events(sim):
    link = InMemoryLink(LinkConfig(latency_s=0.1, jitter_s=0.08, reorder=True), seed=4)
    m = feed(create("CCL-LM-DEPLOYED", sim.initial, 0.0, CFG, link=link, late="reprocess"), sim)
    stats = m.comm_stats()
    assert stats["rollbacks"] > 20 and stats["late"] == 0
    assert max_diff(reference("CCL-LM", sim), m) < 1e-9
    # the same link with "drop" loses exactly the uploads it reordered past a filter time
    link = TapLink(InMemoryLink(LinkConfig(latency_s=0.1, jitter_s=0.08, reorder=True), seed=4))
    dropped = feed(create("CCL-LM-DEPLOYED", sim.initial, 0.0, CFG, link=link, late="drop"), sim)
    expected = expected_late(link.log)
    assert min(expected[k] for k in ("odometry", "landmark", "robot")) > 0
    for kind in ("odometry", "landmark", "robot"):
        assert dropped.accounting.counts[kind]["late"] == expected[kind]
    assert max_diff(m, dropped) > 1e-4


def kind_of(msg):
    if isinstance(msg, OdometryUpload):
        return "odometry"
    return "landmark" if msg.kind == DetectionUpload.LANDMARK else "robot"


def expected_late(arrivals):
    """Uploads stamped before a robot's filter time when they arrive, from the arrival order
    alone: an upload is late iff one about the same robot with a later stamp was fused before
    it (interval inputs and no gate: every fused upload advances its robots' filter time)."""
    late, newest = Counter(), {}
    for msg in arrivals:
        robots = {msg.src, msg.target} if kind_of(msg) == "robot" else {msg.src}
        if any(msg.t_ns < newest.get(r, -1) for r in robots):
            late[kind_of(msg)] += 1
        else:
            for r in robots:
                newest[r] = max(newest.get(r, -1), msg.t_ns)
    return late


def test_drop_counts_exactly_the_uploads_the_link_delayed_past_the_filter_time(sim):
    # every 4th odometry upload of robot 2 is held back 0.3 s; everything else is instant
    def delay(src, payload):
        msg = decode(payload)
        return 0.3 if src == 2 and isinstance(msg, OdometryUpload) and msg.seq % 4 == 0 else 0.0

    link = DelayLink(delay)
    m = feed(create("CCL-DEPLOYED", sim.initial, 0.0, CFG, link=link, late="drop"), sim)
    expected = expected_late(link.log)
    assert set(expected) == {"odometry"} and expected["odometry"] > 10
    counts = m.accounting.counts
    assert counts["odometry"]["late"] == expected["odometry"] == m.comm_stats()["late"]
    assert (
        counts["odometry"]["fused"] + counts["odometry"]["late"] == counts["odometry"]["received"]
    )
    # "reprocess" with the same delays: nothing is late and the result is CCL's
    m = feed(create("CCL-DEPLOYED", sim.initial, 0.0, CFG, link=DelayLink(delay),
                    late="reprocess"), sim)  # fmt: skip
    assert m.comm_stats()["late"] == 0
    assert max_diff(reference("CCL", sim), m) < 1e-9


def test_an_upload_older_than_the_horizon_is_dropped_even_when_reprocessing(sim):
    def delay(src, payload):
        msg = decode(payload)
        return 1.0 if src == 3 and isinstance(msg, OdometryUpload) and msg.seq == 40 else 0.0

    m = create("CCL-DEPLOYED", sim.initial, 0.0, CFG, link=DelayLink(delay), late="reprocess",
               horizon_s=0.5)  # fmt: skip
    feed(m, sim)
    assert m.accounting.counts["odometry"]["late"] == 1
    assert m.comm_stats()["late"] == 1


class TapLink:
    """Counts what an inner link offered and delivered, by message type."""

    def __init__(self, inner):
        self.inner, self.offered, self.delivered, self.log = inner, Counter(), Counter(), []

    def send(self, src, dst, payload, t):
        self.offered[kind_of(decode(payload))] += 1
        self.inner.send(src, dst, payload, t)

    def deliver(self, now):
        out = self.inner.deliver(now)
        for d in out:
            self.log.append(decode(d[3]))
            self.delivered[kind_of(self.log[-1])] += 1
        return out


def test_loss_reduces_fused_counts_by_exactly_what_the_link_dropped(sim):
    link = TapLink(InMemoryLink(LinkConfig(loss=0.2), seed=9))
    m = feed(create("CCL-LM-DEPLOYED", sim.initial, 0.0, CFG, link=link), sim)
    ref = reference("CCL-LM", sim).accounting.counts
    counts = m.accounting.counts
    total_dropped = sum(link.inner.stats.total().dropped_msgs.values())
    assert total_dropped == sum((link.offered - link.delivered).values()) > 30
    for kind in ("odometry", "landmark", "robot"):
        dropped = link.offered[kind] - link.delivered[kind]
        assert dropped > 0
        assert counts[kind]["fused"] == ref[kind]["fused"] - dropped
        assert counts[kind]["lost"] == dropped
        assert counts[kind]["received"] == ref[kind]["received"]


def test_robot_side_accounting_and_bad_options(sim):
    m = create("CCL-DEPLOYED", sim.initial, 0.0, CFG, link=InMemoryLink())
    m.process(OdometryInput(9, 0.1, 0.2, 0.0))  # not a team robot: nothing to send
    feed(m, sim)
    counts = m.accounting.counts
    assert counts["odometry"]["unknown"] == 1
    assert counts["landmark"]["unused"] == counts["landmark"]["received"] > 0  # CCL: no landmarks
    for kind, c in counts.items():
        assert c["received"] == sum(v for k, v in c.items() if k != "received"), kind
    with pytest.raises(ConfigError, match="late"):
        create("CCL-DEPLOYED", sim.initial, 0.0, CFG, late="later")
    with pytest.raises(ConfigError, match="horizon_s"):
        create("CCL-DEPLOYED", sim.initial, 0.0, CFG, late="reprocess", horizon_s=0)


def test_drop_fuses_an_equal_stamp_straggler_against_a_stale_prior_and_counts_it(sim):
    # robot 2's odometry arrives 10 ms after its stamp: after detections of the same instant
    def delay(src, payload):
        return 0.01 if src == 2 and isinstance(decode(payload), OdometryUpload) else 0.0

    m = feed(create("CCL-DEPLOYED", sim.initial, 0.0, CFG, link=DelayLink(delay)), sim)
    about_2 = [ev for ev in sim.events if getattr(ev, "observed", None) is not None
               and 2 in (ev.observer, ev.observed)]  # fmt: skip
    stats = m.comm_stats()
    assert stats["late"] == 0 and stats["out_of_order"] == len(about_2) > 20
    ref = reference("CCL", sim)
    assert max_diff(ref, m) > 1e-4  # the interval up to each such t used the previous input
    m = feed(create("CCL-DEPLOYED", sim.initial, 0.0, CFG, link=DelayLink(delay),
                    late="reprocess"), sim)  # fmt: skip
    # every robot-2 odometry now arrives after robot 3's of the same stamp, which it precedes
    n_odo_2 = sum(1 for ev in sim.events if isinstance(ev, OdometryInput) and ev.robot == 2)
    assert m.comm_stats()["rollbacks"] == n_odo_2 and max_diff(ref, m) < 1e-9
