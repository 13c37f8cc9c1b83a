"""CAN node mock + driver: cadence, lost frames, duplicates, resets, faults, both bus kinds."""

from __future__ import annotations

import itertools
import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY, count_delta
from dcl_hil.drivers.encoder.errors import EncoderTimeout
from dcl_hil.errors import ConfigError
from dcl_hil.transport import SimClock
from dcl_hil.transport.can_bus import SimCanNetwork
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.can_encoder_node import CanEncoderNode
from firmware_mocks.faults import FaultyCanNode

RATE = 2336 * 2 * 3.141592653589793 / 980 * 0.5  # half full speed [rad/s]


@pytest.fixture
def sim():
    """(clock, node, driver) on a simulated CAN segment, node sending every clock step."""
    clock = SimClock(step=1e-3)
    network = SimCanNetwork(lambda: clock.now)
    node_bus, host_bus = network.bus(), network.bus()
    node = FaultyCanNode(CanEncoderNode(AnalyticWheels(RATE, -RATE / 2)))
    clock.add_ticker(lambda now: node.send_due(node_bus, now))
    yield clock, node, CanWheelEncoder(host_bus)
    node_bus.shutdown()
    host_bus.shutdown()


def run(clock, driver, duration):
    out = []
    end = clock.now + duration
    while clock.now < end - 1e-12:
        clock.advance()
        out += driver.poll()
    return out


def test_ticks_at_6_hz_and_status_at_1_hz(sim):
    clock, _node, driver = sim
    samples = run(clock, driver, 3.01)
    assert len(samples) == 18
    stamps = [s.stamp for s in samples]
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert gaps == pytest.approx([1 / 6] * 17, abs=1e-3)  # 1 ms clock step
    assert driver.status is not None and driver.status.seq == 2
    assert [s.seq for s in samples] == list(range(18))


def test_latch_time_is_rx_time_minus_latch_age_and_bus_time(sim):
    clock, node, driver = sim
    first = run(clock, driver, 0.2)[0]
    assert first.latch_age == pytest.approx(node.queue_delay)
    assert first.device_time == pytest.approx(1 / 6, abs=1e-4)
    assert first.stamp > first.device_time


def test_counts_match_the_floored_wheel_angles(sim):
    clock, node, driver = sim
    samples = run(clock, driver, 1.0)
    for s in samples:
        assert (s.left, s.right) == tuple(
            can_codec.wrap_int24(c) for c in node.counts(s.device_time)
        )


def test_lost_frames_are_counted_and_lose_no_distance(sim):
    clock, node, driver = sim
    run(clock, driver, 0.5)
    node.inject("drop", clock.now, duration=0.6, rate=1.0)  # three WHEEL_TICKS
    samples = run(clock, driver, 1.5)
    assert driver.lost == 3
    seqs = [s.seq for s in samples]
    assert any(b - a == 4 for a, b in itertools.pairwise(seqs))
    total = sum(count_delta(b.left, a.left, 24) for a, b in itertools.pairwise(samples))
    assert total == samples[-1].left - samples[0].left  # cumulative counts: nothing missing
    assert not any(s.flags & DISCONTINUITY for s in samples)


def test_duplicates_are_ignored(sim):
    _clock, _node, driver = sim
    msg = can_codec.encode_ticks(10, 10, 0, 0.0, timestamp=1.0)
    assert driver.feed(msg) is not None
    assert driver.feed(msg) is None
    assert driver.duplicates == 1


def test_counter_reset_flag_forces_a_rebaseline(sim):
    clock, node, driver = sim
    run(clock, driver, 1.5)
    node.inject("counter_reset", clock.now)
    samples = run(clock, driver, 1.5)
    flagged = [s for s in samples if s.flags & DISCONTINUITY]
    assert len(flagged) == 1  # caught by the jump check; the later status flag is not a second one
    assert (flagged[0].left, flagged[0].right) == (0, 0)
    assert driver.status.flags & can_codec.FLAG_COUNTER_RESET
    assert driver.discontinuities == 1


def test_a_small_reset_is_caught_by_the_status_flag():
    driver = CanWheelEncoder(bus=None)  # type: ignore[arg-type]
    enc = can_codec.encode_ticks
    driver.feed(can_codec.encode_status(1000, 0, 24.0, 0, timestamp=0.9))
    driver.feed(enc(100, 100, 0, 0.0, timestamp=1.0))
    assert driver.feed(enc(1, 1, 1, 0.0, timestamp=1 + 1 / 6)).flags == 0  # looks like motion
    driver.feed(can_codec.encode_status(2000, can_codec.FLAG_COUNTER_RESET, 24.0, 1, 1.9))
    after = driver.feed(enc(3, 3, 2, 0.0, timestamp=2.0))
    assert after.flags & DISCONTINUITY
    assert after.flags & can_codec.FLAG_COUNTER_RESET


def test_reboot_forces_a_rebaseline(sim):
    clock, node, driver = sim
    run(clock, driver, 2.5)
    node.inject("reboot", clock.now)
    samples = run(clock, driver, 2.5)
    assert sum(bool(s.flags & DISCONTINUITY) for s in samples) == 1


def test_an_impossible_jump_is_a_discontinuity():
    driver = CanWheelEncoder(bus=None)  # type: ignore[arg-type]
    driver.feed(can_codec.encode_ticks(0, 0, 0, 0.0, timestamp=1.0))
    jump = driver.feed(can_codec.encode_ticks(100_000, 0, 1, 0.0, timestamp=1 + 1 / 6))
    assert jump.flags & DISCONTINUITY


def test_deltas_are_modular_across_the_int24_wrap():
    driver = CanWheelEncoder(bus=None)  # type: ignore[arg-type]
    a = driver.feed(can_codec.encode_ticks(2**23 - 100, 0, 0, 0.0, timestamp=1.0))
    b = driver.feed(can_codec.encode_ticks(2**23 + 200, 0, 1, 0.0, timestamp=1 + 1 / 6))
    assert b.left == -(2**23) + 200
    assert count_delta(b.left, a.left, 24) == 300
    assert not b.flags & DISCONTINUITY


def test_encoder_fault_flags_reach_the_samples(sim):
    clock, node, driver = sim
    node.set_encoder_fault(left=False, right=True)
    samples = run(clock, driver, 1.5)
    assert samples[-1].flags & can_codec.FLAG_RIGHT_FAULT
    assert not samples[-1].flags & can_codec.FLAG_LEFT_FAULT


def test_bus_off_loses_frames_not_distance_and_raises_tx_overflow(sim):
    clock, node, driver = sim
    run(clock, driver, 1.2)
    node.inject("bus_off", clock.now, duration=0.5)
    samples = run(clock, driver, 1.5)
    assert driver.lost == 3
    assert driver.status.flags & can_codec.FLAG_TX_OVERFLOW
    assert not any(s.flags & DISCONTINUITY for s in samples)


def test_error_frames_are_counted():
    driver = CanWheelEncoder(bus=None)  # type: ignore[arg-type]
    driver.feed(can.Message(is_error_frame=True, arbitration_id=0x040, data=bytes(8)))
    assert (driver.error_frames, driver.bus_off) == (1, 1)


def test_the_same_frames_over_the_python_can_virtual_bus():
    kwargs = {"interface": "virtual", "channel": "enc-test", "ignore_config": True}
    with can.Bus(preserve_timestamps=True, **kwargs) as tx, can.Bus(**kwargs) as rx:
        node = CanEncoderNode(AnalyticWheels(RATE, RATE))
        driver = CanWheelEncoder(rx, timeout=0.5)
        node.send_due(tx, 1.05)  # six WHEEL_TICKS and one WHEEL_STATUS
        got = [driver.read() for _ in range(6)]
        assert [s.seq for s in got] == list(range(6))
        assert got[-1].left == node.counts(1.0)[0]
        assert driver.poll() == []


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([0x120, 0x121, 0x7FF, 0x040]),
            st.binary(max_size=8),
            st.booleans(),
            st.booleans(),
        ),
        max_size=40,
    )
)
def test_random_frames_never_escape_and_every_frame_is_accounted(frames):
    driver = CanWheelEncoder(bus=None)  # type: ignore[arg-type]
    for k, (arb, data, error, extended) in enumerate(frames):
        msg = can.Message(
            timestamp=k * 0.1,
            arbitration_id=arb,
            data=data,
            is_error_frame=error,
            is_extended_id=extended,
        )
        driver.feed(msg)
    statuses = sum(
        1
        for arb, data, error, extended in frames
        if arb == 0x121 and len(data) == 8 and not error and not extended
    )
    assert driver.status_frames == statuses
    accounted = (
        driver.samples_out
        + driver.duplicates
        + driver.rejected_total
        + driver.ignored
        + driver.error_frames
        + driver.status_frames
    )
    assert accounted == driver.frames == len(frames)


def ticks(left, seq, t, latch_age=0.5e-3):
    return can_codec.encode_ticks(left, left, seq, latch_age, timestamp=t)


def test_a_nan_timestamp_is_rejected_and_the_next_jump_is_still_flagged():
    driver = CanWheelEncoder(bus=None)  # type: ignore[arg-type]
    assert driver.feed(ticks(0, 0, 1.0)) is not None
    assert driver.feed(ticks(100, 1, math.nan)) is None  # counted, never a sample
    assert driver.rejected == {"timestamp": 1}
    jumped = driver.feed(ticks(5_000_000, 2, 1.0 + 2 / 6))
    assert jumped is not None and math.isfinite(jumped.device_time)
    assert jumped.flags & DISCONTINUITY and driver.discontinuities == 1
    assert driver.feed(ticks(5_000_010, 3, math.inf)) is None
    assert driver.rejected == {"timestamp": 2}


def test_stamps_too_far_apart_to_subtract_re_baseline_instead_of_raising():
    driver = CanWheelEncoder(bus=None)  # type: ignore[arg-type]
    driver.feed(ticks(0, 0, -1.7e308))
    far = driver.feed(ticks(10, 1, 1.7e308))
    assert far is not None and far.flags & DISCONTINUITY


def test_bad_driver_settings_name_the_field():
    with pytest.raises(ConfigError, match="t_bus"):
        CanWheelEncoder(bus=None, t_bus=math.nan)  # type: ignore[arg-type]


class _NamelessBus(can.BusABC):
    """A bus that sets no channel_info (python-can's slcan does not either)."""

    def __init__(self, frames):
        super().__init__(channel=None)
        self._frames = list(frames)

    def send(self, msg, timeout=None):
        raise NotImplementedError

    def _recv_internal(self, timeout):
        return (self._frames.pop(0) if self._frames else None), False


def test_the_timeout_says_what_was_expected_what_arrived_and_what_to_check():
    other = can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False)
    status = can_codec.encode_status(1000, 0, 24.0, 0)
    driver = CanWheelEncoder(_NamelessBus([other, other, status]), timeout=0.05)
    with pytest.raises(EncoderTimeout) as info:
        driver.read()
    text = str(info.value)
    assert "unknown" not in text and text.startswith("CAN _NamelessBus bus: expected a new")
    assert "received 1 WHEEL_STATUS, 2 frames with other IDs." in text
    assert "powered" in text and "bitrate" in text
    with pytest.raises(EncoderTimeout, match="received no frame at all"):
        driver.read(0.01)
    driver.bus.shutdown()


def test_a_host_clock_jump_sends_the_last_second_not_the_backlog(sim):
    clock, node, driver = sim
    assert len(run(clock, driver, 1.01)) == 6  # ticks 1..6 by t = 1.0
    frames = node.transmit(2000.0)  # the host's clock jumps ~33 minutes
    ticks = [
        can_codec.decode(m.arbitration_id, m.data)
        for m in frames
        if m.arbitration_id == can_codec.TICKS_ID
    ]
    assert len(ticks) == 6 and len(frames) == 7  # the last second: six ticks, one status
    assert node.skipped == (12_000 - 6 - 6) + (2000 - 1 - 1)
    # the seq numbers of the skipped frames are used up: the driver sees the gap
    assert [t.seq for t in ticks] == [(11_994 + k) % 256 for k in range(6)]
    assert ticks[-1].left == can_codec.wrap_int24(node.counts(12_000 * node.ticks_period)[0])
    assert node.stats()["dropped_frames"] == node.stats()["bus_off_frames"] == 0
