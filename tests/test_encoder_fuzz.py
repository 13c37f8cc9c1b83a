"""Fuzz every encoder-side decoder: any input is decoded or counted, and nothing escapes untyped.

After every feed the accounting identity holds: for the MD49 codecs `bytes_fed == bytes_decoded +
buffered + rejected_bytes`, for the CAN driver every frame lands in exactly one counter. The only
exceptions allowed out of a decoder are none at all (the CAN codec's MalformedFrame is typed and
the driver counts it).
"""

from __future__ import annotations

import math

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder import md49_protocol as p
from dcl_hil.drivers.encoder.can import TICKS_PERIOD, CanWheelEncoder
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY, count_delta
from dcl_hil.drivers.encoder.errors import MalformedFrame
from dcl_hil.drivers.encoder.md49 import MD49

FUZZ = settings(max_examples=100, deadline=None)

# bytes biased toward the MD49's framing: syncs, real commands, unknown commands, anything
md49_byte = st.one_of(
    st.just(p.SYNC),
    st.sampled_from([int(c) for c in p.Command]),
    st.sampled_from([0x20, 0x2E, 0x30, 0x3A, 0x7F, 0xAD, 0xFF]),
    st.integers(0, 255),
)
md49_chunks = st.lists(st.lists(md49_byte, max_size=30).map(bytes), max_size=15)


def balanced(codec) -> bool:
    return codec.bytes_fed == codec.bytes_decoded + codec.buffered + codec.rejected_bytes


@FUZZ
@given(md49_chunks)
def test_md49_board_parser_accounts_for_every_byte(chunks):
    parser = p.CommandParser()
    for chunk in chunks:
        events = parser.feed(chunk)
        assert balanced(parser) and parser.buffered <= 2
        assert sum(parser.rejected.values()) == parser.rejected_bytes
        for event in events:
            assert isinstance(event.command, p.Command) and 0 <= event.index < len(chunk)
            assert (event.data is not None) == (event.command in p.WITH_DATA)


host_op = st.one_of(
    st.tuples(st.just("request"), st.sampled_from(sorted(p.REPLY_LENGTH))),
    st.tuples(st.just("data"), st.binary(max_size=24)),
    st.tuples(st.just("next"), st.none()),
    st.tuples(st.just("abandon"), st.none()),
    st.tuples(st.just("discard"), st.integers(0, 64)),
)


@FUZZ
@given(st.lists(host_op, max_size=60))
def test_md49_host_reply_reader_accounts_for_every_byte(ops):
    reader = p.ReplyReader()
    longest = max(p.REPLY_LENGTH.values())
    for k, (op, arg) in enumerate(ops):
        t = 0.01 * k
        if op == "request" and reader.pending is None:
            assert reader.request(arg, t) == p.encode(arg)
        elif op == "data":
            reader.receive_data(arg, t)
        elif op == "next":
            reply = reader.next_reply()
            if reply is not None:
                assert reply.t_request <= reply.t_arrival <= t
        elif op == "abandon":
            reader.abandon()
        elif op == "discard":
            reader.discard(arg)
        assert balanced(reader) and reader.buffered <= longest
        assert sum(reader.rejected.values()) == reader.rejected_bytes


class GarbagePort:
    """A pyserial-like port whose input is whatever the test pushes into `rx`."""

    name = "fuzz-port"

    def __init__(self) -> None:
        self.rx = bytearray()

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def read(self, n: int) -> bytes:
        out = bytes(self.rx[:n])
        del self.rx[:n]
        return out

    def reset_input_buffer(self) -> None:
        self.rx.clear()

    def write(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass


@FUZZ
@given(st.lists(st.tuples(st.binary(max_size=20), st.floats(0.0, 0.1)), max_size=40))
def test_md49_driver_polls_over_garbage_account_for_every_byte_the_port_received(steps):
    now = [0.0]
    port = GarbagePort()
    md49 = MD49(port, clock=lambda: now[0], sleep=lambda s: None, timeout=0.05)
    delivered = 0
    for chunk, dt in steps:
        if not md49.pending:
            md49.start_read_encoders()
        port.rx += chunk
        delivered += len(chunk)
        ticks = md49.collect()
        if ticks is not None:
            assert ticks.counter_bits == 32 and -(2**31) <= ticks.left < 2**31
        now[0] += dt
        assert balanced(md49.reader)
        assert md49.reader.bytes_fed + port.in_waiting == delivered


@FUZZ
@given(
    st.one_of(st.integers(0, 0x7FF), st.sampled_from([0x120, 0x121]), st.integers(0, 2**29 - 1)),
    st.binary(max_size=64),
)
def test_can_codec_decodes_any_frame_or_raises_the_typed_error(arbitration_id, data):
    try:
        frame = can_codec.decode(arbitration_id, data)
    except MalformedFrame:
        assert arbitration_id in (0x120, 0x121) and len(data) != 8
        return
    if arbitration_id not in (0x120, 0x121):
        assert frame is None
    elif isinstance(frame, can_codec.TicksFrame):
        assert -(2**23) <= frame.left < 2**23 and -(2**23) <= frame.right < 2**23
        assert 0 <= frame.seq <= 255 and 0.0 <= frame.latch_age <= 0.1275
        again = can_codec.encode_ticks(frame.left, frame.right, frame.seq, frame.latch_age)
        assert bytes(again.data) == data  # every bit of WHEEL_TICKS is a signal
    else:
        assert isinstance(frame, can_codec.StatusFrame) and 0 <= frame.flags <= 0x0F


stamp = st.one_of(
    st.floats(0.0, 1e4),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1.7e308, -1.7e308]),
)
can_frame = st.one_of(
    st.builds(
        lambda left, right, seq, age, t: can_codec.encode_ticks(left, right, seq, age, t),
        st.integers(-(2**23), 2**23 - 1),
        st.integers(-(2**23), 2**23 - 1),
        st.integers(0, 255),
        st.floats(0.0, 0.2),
        stamp,
    ),
    st.builds(
        lambda up, flags, t: can_codec.encode_status(up, flags, 24.0, 0, t),
        st.integers(0, 2**32 - 1),
        st.integers(0, 15),
        stamp,
    ),
    st.builds(
        lambda arb, data, error, extended, remote, t: can.Message(
            timestamp=t,
            arbitration_id=arb,
            data=data,
            is_error_frame=error,
            is_extended_id=extended,
            is_remote_frame=remote and not error,
        ),
        st.sampled_from([0x040, 0x120, 0x121, 0x7FF, 0x001]),
        st.binary(max_size=8),
        st.booleans(),
        st.booleans(),
        st.booleans(),
        stamp,
    ),
)


@FUZZ
@given(st.lists(can_frame, max_size=50))
def test_can_driver_accounts_for_every_frame_and_flags_every_impossible_jump(frames):
    driver = CanWheelEncoder(bus=None)  # type: ignore[arg-type]
    last = None
    for k, msg in enumerate(frames, 1):
        sample = driver.feed(msg)
        accounted = (
            driver.samples_out
            + driver.duplicates
            + driver.status_frames
            + driver.ignored
            + driver.error_frames
            + driver.rejected_total
        )
        assert accounted == driver.frames == k
        if sample is None:
            continue
        assert math.isfinite(sample.device_time)
        if last is not None and not sample.flags & DISCONTINUITY:
            dt = sample.device_time - last.device_time
            bound = driver.margin * driver.max_count_rate * (max(dt, 0.0) + 256 * TICKS_PERIOD)
            assert abs(count_delta(sample.left, last.left, 24)) <= bound
            assert abs(count_delta(sample.right, last.right, 24)) <= bound
        last = sample
