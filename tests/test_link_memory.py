"""The in-memory link: each impairment does what its config says, counters add up, seeds repeat."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.errors import ConfigError
from dcl_hil.link import PRESETS, BurstLoss, InMemoryLink, LinkConfig, RecordingLink, link_config


def _send_many(link: InMemoryLink, n: int, dt: float, size: int = 10, src: int = 1, dst: int = 2):
    for k in range(n):
        link.send(src, dst, k.to_bytes(4, "little") + bytes(size - 4), k * dt)


def _conserved(link: InMemoryLink) -> None:
    for d in link.stats.directions.values():
        assert d.offered_msgs == d.delivered_msgs + sum(d.dropped_msgs.values()) + d.in_flight_msgs
        assert d.in_flight_msgs >= 0


def test_perfect_link_delivers_everything_at_send_time_in_order() -> None:
    link = InMemoryLink("perfect")
    link.send(1, 2, b"abc", 0.5)
    link.send(2, 1, b"defg", 0.7)
    assert link.deliver(0.4) == []
    assert link.deliver(1.0) == [(0.5, 1, 2, b"abc"), (0.7, 2, 1, b"defg")]
    s = link.stats.as_dict()
    assert (s["offered_msgs"], s["offered_bytes"], s["delivered_bytes"]) == (2, 7, 7)
    assert s["per_direction"]["1->2"]["delivered_bytes"] == 3
    assert s["per_direction"]["2->1"]["delivered_bytes"] == 4
    assert link.deliver(10.0) == []


def test_latency_holds_messages_until_due() -> None:
    link = InMemoryLink(LinkConfig(latency_s=0.2))
    link.send(1, 2, b"x", 1.0)
    assert link.next_arrival() == pytest.approx(1.2)
    assert link.deliver(1.19) == []
    assert link.in_flight == 1
    _conserved(link)
    [(arrival, *_)] = link.deliver(1.2)
    assert arrival == pytest.approx(1.2)
    assert link.stats[(1, 2)].as_dict()["mean_delay_s"] == pytest.approx(0.2)


def test_bandwidth_serializes_and_queue_overflow_drops() -> None:
    # 125 B at 1000 bit/s = 1 s on air each; all offered at t = 0.
    link = InMemoryLink(LinkConfig(bandwidth_bps=1000.0))
    _send_many(link, 5, 0.0, size=125)
    arrivals = [a for a, *_ in link.deliver(100.0)]
    assert arrivals == pytest.approx([1.0, 2.0, 3.0, 4.0, 5.0])

    link = InMemoryLink(LinkConfig(bandwidth_bps=1000.0, queue_bytes=300))
    _send_many(link, 5, 0.0, size=125)
    assert len(link.deliver(100.0)) == 2
    assert link.stats[(1, 2)].dropped_msgs["queue_full"] == 3
    _conserved(link)


def test_overhead_bytes_use_air_time_but_are_not_payload() -> None:
    link = InMemoryLink(LinkConfig(bandwidth_bps=8000.0, overhead_bytes=28))
    link.send(1, 2, bytes(72), 0.0)
    [(arrival, _, _, payload)] = link.deliver(1.0)
    assert arrival == pytest.approx(0.1)
    assert len(payload) == 72
    assert link.stats[(1, 2)].delivered_bytes == 72


def test_independent_loss_rate_and_seed_reproducibility() -> None:
    def run(seed: int) -> list[int]:
        link = InMemoryLink(LinkConfig(loss=0.3), seed=seed)
        _send_many(link, 20000, 0.001)
        got = [int.from_bytes(p[:4], "little") for *_, p in link.deliver(1e9)]
        assert link.stats[(1, 2)].dropped_msgs["loss"] == 20000 - len(got)
        return got

    a = run(7)
    assert 1 - len(a) / 20000 == pytest.approx(0.3, abs=0.015)
    assert run(7) == a
    assert run(8) != a


def test_gilbert_elliott_bursts_follow_the_chain() -> None:
    ge = BurstLoss(p_enter=0.1, p_exit=0.4, loss_in_burst=1.0, step_s=0.1)
    link = InMemoryLink(LinkConfig(burst_loss=ge), seed=3)
    n = 20000
    _send_many(link, n, 0.1)  # one message per chain step
    got = {int.from_bytes(p[:4], "little") for *_, p in link.deliver(1e9)}
    lost = np.array([k not in got for k in range(n)])
    assert lost.mean() == pytest.approx(ge.stationary_bad, abs=0.02)  # 0.2
    # Bursty, not independent: P(lost | previous lost) = 1 - p_exit = 0.6 >> 0.2.
    assert lost[1:][lost[:-1]].mean() == pytest.approx(0.6, abs=0.03)
    assert link.stats[(1, 2)].dropped_msgs["burst"] == lost.sum()


def test_burst_state_is_shared_within_a_step_and_by_both_directions() -> None:
    ge = BurstLoss(p_enter=0.3, p_exit=0.3, loss_in_burst=1.0, step_s=1.0)
    link = InMemoryLink(LinkConfig(burst_loss=ge), seed=1)
    for step in range(200):
        for j in range(5):
            link.send(1 + j % 2, 2 - j % 2, bytes([j]), step + 0.1 * j)
    per_step: dict[int, int] = {}
    for arrival, *_ in link.deliver(1e9):
        per_step[int(arrival)] = per_step.get(int(arrival), 0) + 1
    assert set(per_step.values()) == {5}  # a step's messages all pass or all fail
    assert 40 < len(per_step) < 160


def test_outages_drop_everything_inside_the_interval() -> None:
    link = InMemoryLink(LinkConfig(outages=((2.0, 3.0),)))
    _send_many(link, 50, 0.1)  # t = 0.0 … 4.9
    times = [a for a, *_ in link.deliver(10.0)]
    assert all(not (2.0 <= t < 3.0) for t in times)
    assert link.stats[(1, 2)].dropped_msgs["outage"] == 10
    assert len(times) == 40


def test_jitter_keeps_fifo_unless_reorder_allowed() -> None:
    for reorder in (False, True):
        link = InMemoryLink(LinkConfig(latency_s=0.05, jitter_s=0.05, reorder=reorder), seed=2)
        _send_many(link, 500, 0.01)
        out = link.deliver(1e9)
        seqs = [int.from_bytes(p[:4], "little") for *_, p in out]
        arrivals = [a for a, *_ in out]
        assert arrivals == sorted(arrivals)
        assert all(a >= k * 0.01 for a, k in zip(arrivals, seqs, strict=True))  # no time travel
        assert (seqs == sorted(seqs)) is (not reorder)


def test_send_rejects_non_bytes_and_self_messages() -> None:
    link = InMemoryLink()
    with pytest.raises(TypeError):
        link.send(1, 2, "text", 0.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="robot 1"):
        link.send(1, 1, b"x", 0.0)


def test_presets_and_yaml_mapping() -> None:
    assert {"perfect", "wifi-good", "wifi-bad", "outage"} <= set(PRESETS)
    assert link_config("perfect") == LinkConfig()
    cfg = link_config(
        {
            "preset": "wifi-bad",
            "loss": 0.5,
            "outages": [[1, 2]],
            "burst_loss": {"p_enter": 0.1, "p_exit": 0.5},
        }
    )
    assert cfg.loss == 0.5
    assert cfg.latency_s == PRESETS["wifi-bad"].latency_s
    assert cfg.outages == ((1, 2),)
    assert cfg.burst_loss == BurstLoss(0.1, 0.5)
    assert link_config({"bandwidth_bps": None}).bandwidth_bps is None


@pytest.mark.parametrize(
    ("mapping", "field"),
    [
        ({"loss": 1.5}, "link.loss"),
        ({"latency_s": -0.1}, "link.latency_s"),
        ({"latency_s": "fast"}, "link.latency_s"),
        ({"bandwidth_bps": 0}, "link.bandwidth_bps"),
        ({"lossy": 0.1}, "link.lossy"),
        ({"preset": "wifi-great"}, "link.preset"),
        ({"outages": [[3, 2]]}, "link.outages[0]"),
        ({"outages": [[3]]}, "link.outages[0]"),
        ({"outages": 5}, "link.outages"),
        ({"burst_loss": {"p_enter": 0.1}}, "link.burst_loss.p_exit"),
        ({"burst_loss": {"p_enter": 0.1, "p_exit": 2}}, "link.burst_loss.p_exit"),
        ({"queue_bytes": 1.5}, "link.queue_bytes"),
        ({"reorder": "yes"}, "link.reorder"),
    ],
)
def test_bad_config_names_the_field(mapping: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        link_config(mapping)
    assert err.value.field == field
    assert str(err.value).startswith(field + ":")


def test_per_message_chain_and_scenario_link_model() -> None:
    from types import SimpleNamespace

    ge = SimpleNamespace(p_good_to_bad=0.1, p_bad_to_good=0.4, loss_in_bad=1.0)
    model = SimpleNamespace(
        latency=0.02, jitter=0.005, loss=0.0, burst=ge, bandwidth=1000.0, outages=((1.0, 2.0),)
    )
    cfg = LinkConfig.from_scenario(model)
    assert cfg.bandwidth_bps == 8000.0
    assert cfg.burst_loss == BurstLoss(0.1, 0.4, 1.0, step_s=None)
    assert cfg.outages == ((1.0, 2.0),)
    # Per-message chain: many messages at one instant still see bursts and the stationary rate.
    link = InMemoryLink(LinkConfig(burst_loss=cfg.burst_loss), seed=5)
    for k in range(20000):
        link.send(1, 2, k.to_bytes(4, "little"), 0.0)
    got = {int.from_bytes(p, "little") for *_, p in link.deliver(1.0)}
    lost = np.array([k not in got for k in range(20000)])
    assert lost.mean() == pytest.approx(0.2, abs=0.02)
    assert lost[1:][lost[:-1]].mean() == pytest.approx(0.6, abs=0.03)
    no_burst = SimpleNamespace(**{**vars(model), "burst": SimpleNamespace(
        p_good_to_bad=0.0, p_bad_to_good=1.0, loss_in_bad=1.0), "bandwidth": 0.0})  # fmt: skip
    cfg = LinkConfig.from_scenario(no_burst)
    assert cfg.burst_loss is None and cfg.bandwidth_bps is None


def test_recording_link_keeps_what_was_offered() -> None:
    link = RecordingLink(InMemoryLink(LinkConfig(outages=((1.0, 2.0),))))
    link.send(1, 2, b"a", 0.5)
    link.send(2, 1, bytearray(b"bc"), 1.5)  # dropped by the outage, still recorded
    assert link.sent == [(0.5, 1, 2, b"a"), (1.5, 2, 1, b"bc")]
    assert link.deliver(3.0) == [(0.5, 1, 2, b"a")]
    assert link.stats[(2, 1)].dropped_msgs["outage"] == 1
