"""CAN node fault kinds in lockstep on a simulated segment, seen by this project's CAN driver:
what a receiver gets, nothing lost uncounted, and odometry losing no distance beyond what a
fault hides (a stuck counter hides what the wheels turned; a reset or reboot one tick interval)."""

from __future__ import annotations

import math

import pytest

from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY
from dcl_hil.transport import SimClock
from dcl_hil.transport.can_bus import SimCanNetwork
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.can_encoder_node import CanEncoderNode
from firmware_mocks.faults import FaultLog, FaultyCanNode, parse_schedule
from tests.fault_odometry import integrate

RATE = 2.0 * 0.5 / 0.125  # 0.5 m/s rims [rad/s]
SCALE = 980 / (2 * math.pi)
PERIOD = 1.0 / 6.0


def run(*entries: dict, duration: float = 4.0, t0: float = -10.0, seed: int = 0):
    """(samples, node, driver, frames heard) of a node rolling since `t0` with the schedule."""
    clock = SimClock(step=1e-3)
    network = SimCanNetwork(lambda: clock.now)
    node_bus, host_bus = network.bus(), network.bus()
    wheels = AnalyticWheels(RATE, RATE, t0=t0)
    schedule = parse_schedule([{"device": "can", **e} for e in entries])
    node = FaultyCanNode(CanEncoderNode(wheels), schedule, seed=seed, log=FaultLog())
    clock.add_ticker(lambda now: node.send_due(node_bus, now))
    driver = CanWheelEncoder(host_bus)
    heard, samples = [], []
    while clock.now < duration - 1e-9:
        clock.advance()
        while (msg := host_bus.recv(0.0)) is not None:
            heard.append(msg)
            if (s := driver.feed(msg)) is not None:
                samples.append(s)
    node_bus.shutdown()
    host_bus.shutdown()
    return samples, node, driver, heard


def truth(t: float, t0: float = -10.0) -> int:
    """The node's count at `t` had nothing been reset (it boots at 0 counting from 0)."""
    return math.floor(RATE * (t - t0) * SCALE) - math.floor(RATE * -t0 * SCALE)


def conserved(node: FaultyCanNode) -> bool:
    s = node.stats()
    lost = s["dropped_frames"] + s["stall_lost_frames"]
    return s["node_frames"] - lost == s["handed_on_frames"] + node.held


def ticks(heard):
    return [
        (m.timestamp, can_codec.decode(m.arbitration_id, m.data))
        for m in heard
        if m.arbitration_id == 0x120
    ]


def assert_exact_distance(samples) -> None:
    total, gaps = integrate(samples)
    assert gaps == []
    assert total == samples[-1].left - samples[0].left
    assert abs(samples[-1].left - truth(samples[-1].device_time)) <= 1  # (latch time's floats)


def test_a_drop_burst_loses_frames_not_distance():
    samples, node, driver, _ = run({"at": 1.2, "duration": 0.6, "kind": "drop", "rate": 1.0})
    assert node.stats()["dropped_frames"] == driver.lost == 3
    assert_exact_distance(samples)
    assert conserved(node)


def test_random_drops_are_deterministic_for_a_seed():
    entry = {"at": 0.0, "kind": "drop", "rate": 0.3}
    seqs = [[s.seq for s in run(entry, seed=seed)[0]] for seed in (1, 1, 2)]
    assert seqs[0] == seqs[1] != seqs[2]
    samples, node, driver, _ = run(entry, seed=1)
    assert driver.lost > 0 and conserved(node)
    assert_exact_distance(samples)


def test_a_stall_holds_its_fifo_and_sends_it_at_the_end():
    samples, node, driver, heard = run({"at": 1.2, "duration": 0.5, "kind": "stall", "fifo": 2})
    got = ticks(heard)
    assert not any(1.2 < t < 1.7 for t, _ in got)
    burst = [f.seq for t, f in got if t == pytest.approx(1.7, abs=2e-3)]
    assert len(burst) == 2 and burst[1] == burst[0] + 1  # the first two held; the third lost
    s = node.stats()
    assert (s["stall_held_frames"], s["stall_lost_frames"], driver.lost) == (2, 1, 1)
    assert_exact_distance(samples)
    assert conserved(node)


def test_late_frames_reach_the_bus_later_in_order_with_the_node_s_latch_age():
    samples, node, _, heard = run({"at": 1.0, "duration": 1.0, "kind": "late", "delay": 0.3})
    stamps = [t for t, _ in ticks(heard)]
    assert stamps == sorted(stamps)
    for s in samples:  # what a receiver sees: on the bus 0.3 s after the latch the frame reports
        delay = 0.3 if 1.3 < s.stamp < 2.14 else 0.0  # later ones queue behind the last late one
        k = round((s.stamp - delay) / PERIOD)
        assert (
            s.stamp == pytest.approx(k * PERIOD + 0.5e-3 + delay, abs=1e-3) or 2.0 < s.stamp < 2.14
        )
        assert s.latch_age == pytest.approx(0.5e-3)
    assert node.stats()["late_frames"] == 7
    assert_exact_distance(samples)


def test_bus_off_loses_frames_raises_tx_overflow_and_loses_no_distance():
    samples, node, driver, _ = run({"at": 1.2, "duration": 0.5, "kind": "bus_off"})
    assert node.stats()["bus_off_frames"] == 3 and driver.lost == 3
    assert driver.status.flags & can_codec.FLAG_TX_OVERFLOW
    assert_exact_distance(samples)


@pytest.mark.parametrize(
    ("kind", "at"),
    [
        ("counter_reset", 1.55),  # seen at once by the jump check (~1900 counts gone)
        ("reboot", 0.45),  # ~560 counts: within the jump bound; seen by seq restarting
    ],
)
def test_a_restart_of_the_counters_costs_one_interval_never_a_jump(kind, at):
    samples, _node, driver, _ = run({"at": at, "kind": kind}, t0=0.0, duration=3.5)
    total, [(before, back)] = integrate(samples)
    assert before < at < back <= at + PERIOD + 1e-3
    assert driver.discontinuities == 1
    after = next(s for s in samples if s.device_time > at)
    assert 0 <= after.left <= truth(after.device_time + 1e-3, 0.0) - truth(at, 0.0)
    hidden = truth(back, 0.0) - truth(before, 0.0)
    whole = truth(samples[-1].device_time, 0.0) - truth(samples[0].device_time, 0.0)
    assert abs(total - (whole - hidden)) <= 2
    if kind == "reboot":
        assert driver.restarts == 1 and driver.lost == 0
        assert after.seq == 0
    else:
        assert driver.status.flags & can_codec.FLAG_COUNTER_RESET


def test_stuck_counters_freeze_while_the_wheels_turn_and_resume_from_there():
    samples, _node, driver, _ = run({"at": 1.0, "duration": 1.0, "kind": "stuck"})
    frozen = [s.left for s in samples if 1.01 < s.device_time < 2.0]
    assert len(frozen) == 6 and len(set(frozen)) == 1
    total, gaps = integrate(samples)
    assert gaps == [] and driver.discontinuities == 0
    whole = truth(samples[-1].device_time) - truth(samples[0].device_time)
    hidden = RATE * 1.0 * SCALE  # what the wheels turned while it was stuck
    assert abs(total - (whole - hidden)) <= 2


def test_inject_and_clear_from_python_and_the_log_has_the_schedule_times():
    node = FaultyCanNode(CanEncoderNode(AnalyticWheels(RATE, RATE)), log=FaultLog())
    node.transmit(0.5)
    node.inject("bus_off", 0.5, duration=2.0)
    node.inject("counter_reset", 0.7)
    node.transmit(1.0)
    node.clear(1.2)
    assert node.transmit(1.5) != []  # back on the bus at once
    got = [(e["kind"], e["phase"], e["t"]) for e in node.fault_log]
    assert got == [
        ("bus_off", "start", 0.5),
        ("counter_reset", "start", 0.7),
        ("counter_reset", "end", 0.7),
        ("bus_off", "end", 1.2),
    ]
    assert node.stats()["bus_off_frames"] == 5  # ticks at 4/6 … 7/6, status at 1.0
    assert node.fault_flags & can_codec.FLAG_COUNTER_RESET


def test_samples_from_a_healthy_node_are_untouched_by_the_wrapper():
    bare = CanEncoderNode(AnalyticWheels(RATE, -RATE))
    wrapped = FaultyCanNode(CanEncoderNode(AnalyticWheels(RATE, -RATE)))
    for t in (0.3, 0.9, 2.5, 2.5, 40.0):
        a, b = bare.transmit(t), wrapped.transmit(t)
        assert [(m.timestamp, bytes(m.data)) for m in a] == [
            (m.timestamp, bytes(m.data)) for m in b
        ]
    assert not any(s.flags & DISCONTINUITY for s in run()[0][1:])
