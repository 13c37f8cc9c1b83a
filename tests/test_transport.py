"""The timed wire, the simulated clock and wrong-baud garbling."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dcl_hil.transport import SimClock, TimedWire, WirePort, byte_time, resample, wire_pair


def test_bytes_arrive_at_the_line_rate():
    wire = TimedWire(115200)
    last = wire.send(b"\x00" * 100, t=1.0)
    assert last == pytest.approx(1.0 + 100 * 10 / 115200)
    assert wire.receive(1.0) == b""
    assert len(wire.receive(1.0 + 10.5 * byte_time(115200))) == 10
    assert len(wire.receive(last)) == 90
    assert wire.last_arrival == pytest.approx(last)


def test_back_to_back_sends_queue_behind_each_other():
    wire = TimedWire(38400)
    first_end = wire.send(b"ab", t=0.0)
    second_end = wire.send(b"cd", t=0.0)  # handed over before the line is free
    assert second_end == pytest.approx(first_end + 2 * byte_time(38400))
    assert wire.receive(second_end) == b"abcd"


def test_a_wire_never_exceeds_the_line_rate():
    wire = TimedWire(115200)
    for k in range(1000):
        wire.send(b"x" * 7, t=k * 1e-5)  # offered far faster than the line carries
    window = 0.1
    assert len(wire.receive(window)) <= window / byte_time(115200) + 1


@given(st.binary(min_size=1, max_size=64))
def test_same_baud_is_identity(data):
    assert resample(data, 115200, 115200) == data


@given(st.binary(min_size=8, max_size=64))
def test_wrong_baud_is_garbage(data):
    garbled = resample(data, 115200, 9600)
    assert garbled != data
    assert len(garbled) < len(data)  # a slow receiver sees fewer, wider bytes


def test_resample_reproduces_a_receiver_at_half_rate():
    # 0xFF sent at 2x: the start bit (one sender bit = half a receiver bit) is a glitch,
    # so a 2x-slow receiver sees nothing that survives its mid-bit check.
    assert resample(b"\xff", 19200, 9600) == b""
    # 0x00 at 2x: a low run of 9 sender bits = 4.5 receiver bits. Sampled at centres 1, 3, 5, 7
    # (start, d0, d1, d2) it is low, from 9 on high: start + three 0 bits, then 1s.
    assert resample(b"\x00", 19200, 9600) == bytes([0b11111000])


def test_wire_port_read_advances_the_clock_and_stamps_arrival():
    clock = SimClock(step=0.001)
    host_to_dev, dev_to_host = wire_pair(115200, 115200)
    port = WirePort(dev_to_host, host_to_dev, clock, timeout=0.5)
    dev_to_host.send(b"hello", t=0.01)
    assert port.read(5) == b"hello"
    assert port.last_arrival_time() == pytest.approx(0.01 + 5 * byte_time(115200))
    assert 0.01 <= clock.now <= 0.02
    port.write(b"\xa5\x25")
    assert host_to_dev.receive(clock.now + 1) == b"\xa5\x25"


def test_wire_port_read_times_out_in_simulated_time():
    clock = SimClock(step=0.01)
    host_to_dev, dev_to_host = wire_pair(115200, 115200)
    port = WirePort(dev_to_host, host_to_dev, clock, timeout=0.2)
    assert port.read(3) == b""
    assert clock.now == pytest.approx(0.2)


def test_wire_port_baud_change_garbles_like_hardware():
    clock = SimClock()
    host_to_dev, dev_to_host = wire_pair(115200, 115200)
    port = WirePort(dev_to_host, host_to_dev, clock, timeout=0.1)
    port.baudrate = 9600
    dev_to_host.send(b"\xa5\x5a\x14\x00\x00\x00\x04", t=clock.now)
    assert port.read(7) != b"\xa5\x5a\x14\x00\x00\x00\x04"


def test_dtr_reaches_the_device_with_its_time():
    seen = []
    clock = SimClock()
    a, b = wire_pair(115200, 115200)
    port = WirePort(b, a, clock, on_dtr=lambda level, t: seen.append((level, t)))
    clock.advance(0.5)
    port.dtr = False
    assert seen == [(False, 0.5)]
