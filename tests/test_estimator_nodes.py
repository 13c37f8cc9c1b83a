"""Per-node DCL: one instance per robot, joined only by link endpoints, equals the team DCL."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.estimator import create
from dcl_hil.estimator.dcl import DCL, DCLLM, settle
from dcl_hil.estimator.errors import EstimatorError
from dcl_hil.estimator.events import (
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.messages import BROADCAST, CENTRE, ObservationNotice
from dcl_hil.estimator.models import ProcessNoise
from dcl_hil.link import InMemoryLink, LinkConfig, LinkHub
from tests.estimator_sim import simulate

CFG = FilterConfig(noise=ProcessNoise(0.02**2, 0.05**2), gate=None, input_mode="interval",
                   landmarks={10: (0.0, 5.0)})  # fmt: skip
SCHEDULE = {0: [(1, 2)], 2: [(3, 1)], 4: [(2, 3)]}


def _sim():
    return simulate(np.random.default_rng(11), 3, 160, 0.125, CFG,
                    lambda k: SCHEDULE.get(k % 6, []), landmark_robots=(1,))  # fmt: skip


def owner(ev) -> int:
    return ev.observer if isinstance(ev, RobotObservation) else ev.robot


def run_nodes(cls, sim, link_config, **options):
    """One DCL per robot, each knowing only its own initial belief; events go to their robot."""
    hub = LinkHub(InMemoryLink(link_config))
    nodes = {
        r: cls({r: sim.initial[r]}, 0.0, CFG, link=hub.endpoint({r}), local={r}, **options)
        for r in sim.initial
    }

    for ev in sim.events:
        nodes[owner(ev)].process(ev)
        settle(nodes.values(), ev.t, hub.next_arrival)
    settle(nodes.values(), sim.events[-1].t + 2.0, hub.next_arrival)
    return nodes


def run_team(cls, sim, link_config, **options):
    team = cls(sim.initial, 0.0, CFG, link=InMemoryLink(link_config), **options)
    for ev in sim.events:
        team.process(ev)
    team.flush(sim.events[-1].t + 2.0)
    return team


def assert_same(team, nodes, tol):
    for r, node in nodes.items():
        xt, Pt = team.estimate(r)
        xn, Pn = node.estimate(r)
        np.testing.assert_allclose(xn, xt, rtol=0, atol=tol)
        np.testing.assert_allclose(Pn, Pt, rtol=0, atol=tol)
    fused = sum(n.accounting.counts["robot"]["fused"] for n in nodes.values())
    assert fused == team.accounting.counts["robot"]["fused"] > 20
    assert sum(n.comm["bytes"] for n in nodes.values()) == team.comm["bytes"]


@pytest.mark.parametrize("cls", [DCL, DCLLM])
def test_split_nodes_equal_single_process_dcl_on_a_perfect_link(cls):
    sim = _sim()
    team = create(cls.name, sim.initial, 0.0, CFG)  # the default instant link
    for ev in sim.events:
        team.process(ev)
    nodes = run_nodes(cls, sim, LinkConfig())
    assert_same(team, nodes, 1e-9)
    # the split run is informative: relative updates pulled the nodes away from dead reckoning
    dr = create("DR", sim.initial, 0.0, CFG)
    for ev in sim.events:
        dr.process(ev)
    assert np.abs(dr.estimate(2)[0] - nodes[2].estimate(2)[0]).max() > 1e-3


def test_split_nodes_equal_team_dcl_under_the_same_latency():
    sim = _sim()
    lat = LinkConfig(latency_s=0.2)  # an exchange (3 messages) outlasts the 0.25 s schedule
    team = run_team(DCLLM, sim, lat)
    nodes = run_nodes(DCLLM, sim, lat)
    assert_same(team, nodes, 1e-9)
    # latency made exchanges collide: the same measurements were refused on both sides
    busy = sum(n.accounting.counts["robot"]["busy"] for n in nodes.values())
    assert busy == team.accounting.counts["robot"]["busy"] > 0


def test_a_node_knows_the_observed_robot_by_id_only_and_refuses_foreign_state():
    sent = []

    class Wire:
        def send(self, src, dst, payload, t):
            sent.append((src, dst, payload))

        def deliver(self, now):
            return []

    x0, P0 = np.zeros(3), 0.01 * np.eye(3)
    R = np.diag([0.01, 0.001])
    node = DCL({1: (x0, P0)}, 0.0, CFG, link=Wire(), local={1})
    node.process(OdometryInput(2, 0.1, 0.3, 0.0))  # another robot's input: not this node's
    node.process(LandmarkObservation(2, 0.1, 10, 5.0, 0.0, R))
    node.process(RobotObservation(1, 7, 0.2, 1.0, 0.1, R))  # robot 7 lives elsewhere
    assert node.accounting.counts["odometry"]["unknown"] == 1
    assert [(s, d) for s, d, _ in sent] == [(1, 7)]
    assert isinstance(ObservationNotice.from_bytes(sent[0][2]), ObservationNotice)
    with pytest.raises(EstimatorError):
        node.estimate(7)
    restricted = DCL({1: (x0, P0)}, 0.0, CFG, link=Wire(), local={1}, peers={2})
    restricted.process(RobotObservation(1, 3, 0.2, 1.0, 0.1, R))
    assert restricted.accounting.counts["robot"]["unknown"] == 1


def test_a_message_for_a_robot_hosted_elsewhere_raises():
    link = InMemoryLink()
    a = DCL({1: (np.zeros(3), np.eye(3))}, 0.0, CFG, link=link, local={1})
    link.send(1, 2, ObservationNotice(1, 2, 1, 0).to_bytes(), 0.0)
    with pytest.raises(EstimatorError, match="LinkHub"):
        a.poll(0.0)


def free_endpoints(n: int) -> list[str]:
    """n loopback TCP endpoints on ports the OS had free just now."""
    import socket

    out = []
    for _ in range(n):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            out.append(f"tcp/127.0.0.1:{s.getsockname()[1]}")
    return out


@pytest.mark.realtime
def test_two_nodes_over_zenoh_equal_the_team_dcl():
    """The same split nodes on real Zenoh sessions (loopback). The links' clock is the event
    time, held while an exchange is in transit, so the result is the instant-exchange one."""
    import time

    from dcl_hil.link.zenoh_link import ZenohLink

    sim = simulate(np.random.default_rng(3), 2, 48, 0.125, CFG, lambda k: [(1, 2)] if k % 2 else
                   [(2, 1)] if k % 3 == 0 else [])  # fmt: skip
    now = [0.0]
    clock = lambda: now[0]  # noqa: E731
    ep1, ep2 = free_endpoints(2)
    with (
        ZenohLink([1], listen=[ep1], clock=clock) as l1,
        ZenohLink([2], listen=[ep2], connect=[ep1], clock=clock) as l2,
    ):
        deadline = time.monotonic() + 10.0
        while not l2.deliver(0.0):  # until the sessions have met
            assert time.monotonic() < deadline, "zenoh peers did not connect within 10 s"
            l1.send(1, 2, b"hello", 0.0)
            time.sleep(0.02)
        time.sleep(0.1)
        l2.deliver(0.0)
        nodes = {r: DCL({r: sim.initial[r]}, 0.0, CFG, link=link, local={r})
                 for r, link in ((1, l1), (2, l2))}  # fmt: skip
        for ev in sim.events:
            now[0] = ev.t
            nodes[owner(ev)].process(ev)
            deadline = time.monotonic() + 5.0
            while any(a.pending for n in nodes.values() for a in n.agents.values()):
                assert time.monotonic() < deadline, "an exchange did not complete over zenoh"
                for n in nodes.values():
                    n.poll(ev.t)
                time.sleep(0.001)
    team = create("DCL", sim.initial, 0.0, CFG)
    for ev in sim.events:
        team.process(ev)
    for r, node in nodes.items():
        np.testing.assert_allclose(node.estimate(r)[0], team.estimate(r)[0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(node.estimate(r)[1], team.estimate(r)[1], rtol=0, atol=1e-9)
    assert sum(n.accounting.counts["robot"]["fused"] for n in nodes.values()) > 20


def test_three_nodes_route_third_party_rows_through_the_hub_and_equal_schmidt_ccl():
    """The loop (12)(31)(23) with one node per robot: each exchange's ThirdPartyUpdate is one
    broadcast that the hub hands to every endpoint, and every node's factors rebuild the
    centralized (Schmidt) cross-covariances of the pairs it is part of."""
    sim = _sim()
    hub = LinkHub(InMemoryLink(LinkConfig()))
    nodes = {r: DCLLM({r: sim.initial[r]}, 0.0, CFG, link=hub.endpoint({r}), local={r})
             for r in sim.initial}  # fmt: skip
    centre = hub.endpoint({CENTRE}, broadcasts=False)  # e.g. a deployed CCL's: opted out
    for ev in sim.events:
        nodes[owner(ev)].process(ev)
        settle(nodes.values(), ev.t, hub.next_arrival)
        assert centre.deliver(ev.t) == []
    oracle = create("SCHMIDT-CCL", sim.initial, 0.0, CFG, use_landmarks=True)
    for ev in sim.events:
        oracle.process(ev)
    for a, b in [(1, 2), (1, 3), (2, 3)]:
        sa, sb = nodes[a].agents[a].sigma.get(b), nodes[b].agents[b].sigma.get(a)
        np.testing.assert_allclose(sa @ sb.T, oracle.covariance(a, b), rtol=0, atol=1e-12)
    for r, node in nodes.items():
        np.testing.assert_allclose(node.estimate(r)[1], oracle.estimate(r)[1], rtol=0, atol=1e-12)
    broadcasts = [hub.stats[(r, BROADCAST)] for r in nodes]
    assert all(d.offered_msgs > 20 and d.delivered_msgs == d.offered_msgs for d in broadcasts)
    assert not hub.unrouted
    assert not any(n.comm[k] for n in nodes.values() for k in ("gaps", "conflicts", "ci"))


@pytest.mark.realtime
def test_three_nodes_over_zenoh_exchange_third_party_rows_and_equal_the_team_dcl():
    """Three Zenoh sessions (loopback), a loop schedule: each node subscribes to the broadcast
    key as well as its own, so every exchange's rows reach both other nodes; after each event
    the test waits until every broadcast has arrived, so the order is the instant-link one."""
    import time

    from dcl_hil.link.zenoh_link import ZenohLink

    loop = {1: [(1, 2)], 3: [(2, 3)], 5: [(3, 1)]}
    sim = simulate(np.random.default_rng(3), 3, 48, 0.125, CFG, lambda k: loop.get(k % 6, []))
    now = [0.0]
    clock = lambda: now[0]  # noqa: E731
    eps = free_endpoints(3)
    with (
        ZenohLink([1], listen=[eps[0]], clock=clock) as l1,
        ZenohLink([2], listen=[eps[1]], connect=eps[:1], clock=clock) as l2,
        ZenohLink([3], listen=[eps[2]], connect=eps[:2], clock=clock) as l3,
    ):
        links = {1: l1, 2: l2, 3: l3}
        deadline = time.monotonic() + 10.0
        while not all(links[b].deliver(0.0) for b in (2, 3)):  # until the sessions have met
            assert time.monotonic() < deadline, "zenoh peers did not connect within 10 s"
            for b in (2, 3):
                l1.send(1, b, b"hello", 0.0)
            time.sleep(0.05)
        time.sleep(0.2)
        for link in links.values():
            link.deliver(0.0)

        def settled() -> bool:
            if any(a.pending for n in nodes.values() for a in n.agents.values()):
                return False
            return all(links[r].stats[(src, BROADCAST)].delivered_msgs
                       == links[src].stats[(src, BROADCAST)].offered_msgs
                       for src in links for r in links if r != src)  # fmt: skip

        nodes = {r: DCL({r: sim.initial[r]}, 0.0, CFG, link=link, local={r})
                 for r, link in links.items()}  # fmt: skip
        for ev in sim.events:
            now[0] = ev.t
            nodes[owner(ev)].process(ev)
            deadline = time.monotonic() + 5.0
            while not settled():
                assert time.monotonic() < deadline, "an exchange did not complete over zenoh"
                for n in nodes.values():
                    n.poll(ev.t)
                time.sleep(0.001)
            for n in nodes.values():
                n.poll(ev.t)
    team = create("DCL", sim.initial, 0.0, CFG)
    for ev in sim.events:
        team.process(ev)
    assert_same(team, nodes, 1e-9)
    rows = [n.comm_stats().get("bytes_ThirdPartyUpdate", 0) for n in nodes.values()]
    assert all(rows) and sum(rows) == team.comm_stats()["bytes_ThirdPartyUpdate"]
    assert not any(n.comm[k] for n in nodes.values() for k in ("gaps", "conflicts", "ci"))
