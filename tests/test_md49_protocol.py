"""MD49 codec: byte-exact exchanges from the reference, decoding regressions, the board parser."""

from __future__ import annotations

import itertools
import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dcl_hil.drivers.encoder import md49_protocol as p
from dcl_hil.drivers.encoder.errors import EncoderUsageError
from dcl_hil.drivers.encoder.md49_protocol import Command as C


def test_every_get_has_its_documented_reply_length_and_sets_have_none():
    lengths = {0x21: 1, 0x22: 1, 0x23: 4, 0x24: 4, 0x25: 8, 0x26: 1, 0x27: 1, 0x28: 1}
    lengths |= {0x29: 1, 0x2A: 1, 0x2B: 1, 0x2C: 3, 0x2D: 1}
    assert {int(c): n for c, n in p.REPLY_LENGTH.items()} == lengths
    assert {int(c) for c in C if c not in p.REPLY_LENGTH} == set(range(0x31, 0x3A))
    assert {int(c) for c in p.WITH_DATA} == {0x31, 0x32, 0x33, 0x34}


def test_requests_are_sync_command_and_optional_data():
    assert p.encode(C.GET_VOLTS) == b"\x00\x26"
    assert p.encode(C.GET_ENCODERS) == b"\x00\x25"
    assert p.encode(C.SET_SPEED_1, 0x00) == b"\x00\x31\x00"
    assert p.encode(C.RESET_ENCODERS) == b"\x00\x35"
    with pytest.raises(ValueError):
        p.encode(C.SET_MODE)
    with pytest.raises(ValueError):
        p.encode(C.GET_MODE, 1)
    with pytest.raises(ValueError):
        p.encode(C.SET_SPEED_1, 256)


@pytest.mark.parametrize(
    ("raw", "value"),
    [
        (b"\x00\x00\x03\xd4", 980),  # the sign-extension bug decodes this as -44
        (b"\xff\xff\xfc\x2c", -980),
        (b"\x80\x00\x00\x00", -(2**31)),
        (b"\x7f\xff\xff\xff", 2**31 - 1),
        (b"\x00\x10\x56\x32", 1_070_642),
    ],
)
def test_counts_decode_as_signed_big_endian(raw, value):
    assert p.decode_reply(C.GET_ENCODER_1, raw) == value
    assert p.encode_reply(C.GET_ENCODER_2, value) == raw


def test_get_encoders_reply_is_two_big_endian_int32():
    assert p.encode_reply(C.GET_ENCODERS, (980, -980)) == bytes.fromhex("000003D4FFFFFC2C")
    assert p.decode_reply(C.GET_ENCODERS, bytes.fromhex("000003D4FFFFFC2C")) == (980, -980)


def test_counters_wrap_modulo_2_32():
    assert p.wrap_int32(2**31) == -(2**31)
    assert p.wrap_int32(-(2**31) - 1) == 2**31 - 1
    assert p.encode_reply(C.GET_ENCODERS, (2**31 + 5, -(2**31) - 1)) == struct.pack(
        ">ii", -(2**31) + 5, 2**31 - 1
    )


def test_short_replies_never_decode():
    with pytest.raises(ValueError):
        p.decode_reply(C.GET_ENCODERS, b"\x00" * 7)


@pytest.mark.parametrize(
    ("mode", "value", "byte"), [(0, 128, 0x80), (0, 0, 0x00), (1, -128, 0x80), (1, -1, 0xFF)]
)
def test_speed_bytes_per_mode(mode, value, byte):
    assert p.speed_byte(value, mode) == byte
    assert p.speed_value(byte, mode) == value


def test_speed_encoding_rejects_values_outside_the_mode():
    with pytest.raises(ValueError):
        p.speed_byte(-1, 0)
    with pytest.raises(ValueError):
        p.speed_byte(128, 3)


def test_parser_takes_0x00_as_data_inside_a_frame():
    parser = p.CommandParser()
    events = parser.feed(b"\x00\x31\x00\x00\x32\x00\x00\x25")
    assert [(e.command, e.data) for e in events] == [
        (C.SET_SPEED_1, 0),
        (C.SET_SPEED_2_TURN, 0),
        (C.GET_ENCODERS, None),
    ]
    assert (parser.rejected_bytes, parser.bytes_decoded) == (0, 8)


def test_parser_tolerates_repeated_sync_and_counts_junk_and_unknown_commands():
    parser = p.CommandParser()
    events = parser.feed(b"\x55\xaa\x00\x00\x00\x26\x00\x7f\x00\x2d")
    assert [e.command for e in events] == [C.GET_VOLTS, C.GET_ERROR]
    assert parser.rejected == {"hunt": 2, "repeated_sync": 2, "unknown_command": 2}
    assert parser.bytes_decoded == 4


@given(st.binary(max_size=80), st.lists(st.integers(0, 80), max_size=10))
def test_a_stream_split_anywhere_parses_identically(data, cuts):
    whole = [(e.command, e.data) for e in p.CommandParser().feed(data)]
    parser = p.CommandParser()
    pieces = []
    bounds = [0, *sorted(c for c in cuts if c <= len(data)), len(data)]
    for a, b in itertools.pairwise(bounds):
        pieces += [(e.command, e.data) for e in parser.feed(data[a:b])]
    assert pieces == whole


def test_reply_reader_pairs_bytes_with_the_outstanding_request():
    reader = p.ReplyReader()
    assert reader.request(C.GET_ENCODERS, t=1.0) == b"\x00\x25"
    reader.receive_data(bytes.fromhex("000003D4FFFF"), t=1.002)
    assert reader.next_reply() is None  # never a partial decode
    reader.receive_data(bytes.fromhex("FC2C"), t=1.003)
    reply = reader.next_reply()
    assert reply is not None
    assert (reply.value, reply.t_request, reply.t_arrival) == ((980, -980), 1.0, 1.003)


def test_reply_reader_counts_late_and_partial_bytes():
    reader = p.ReplyReader()
    reader.request(C.GET_ENCODERS, 0.0)
    reader.receive_data(b"\x01\x02\x03", 0.01)
    reader.abandon()
    reader.receive_data(b"\x04\x05\x06\x07\x08", 0.02)  # late reply, no request outstanding
    assert (reader.misses, reader.rejected_bytes, reader.replies) == (1, 8, 0)


@given(st.lists(st.binary(max_size=20), max_size=20))
def test_random_bytes_into_the_host_reader_are_decoded_or_counted(chunks):
    reader = p.ReplyReader()
    total = 0
    decoded = 0
    for k, chunk in enumerate(chunks):
        if reader.pending is None and k % 2 == 0:
            reader.request(C.GET_ENCODERS, float(k))
        reader.receive_data(chunk, float(k))
        total += len(chunk)
        if reader.next_reply() is not None:
            decoded += 8
    reader.abandon()
    assert decoded + reader.rejected_bytes == total


def test_a_sync_before_an_unknown_command_and_repeated_syncs_are_counted():
    parser = p.CommandParser()
    events = parser.feed(bytes.fromhex("00AD00000025"))  # 3 of these 6 bytes went uncounted
    assert [e.command for e in events] == [C.GET_ENCODERS]
    assert parser.rejected == {"unknown_command": 2, "repeated_sync": 2}
    assert (parser.bytes_fed, parser.bytes_decoded, parser.buffered) == (6, 2, 0)
    parser.feed(b"\x00\x31")  # an open frame is buffered, not lost
    assert parser.buffered == 2 and parser.bytes_fed == 8
    assert parser.bytes_fed == parser.bytes_decoded + parser.buffered + parser.rejected_bytes


@pytest.mark.parametrize("speed", [math.nan, math.inf, -math.inf])
def test_a_non_finite_wheel_speed_is_a_typed_error_naming_the_value(speed):
    with pytest.raises(EncoderUsageError, match="not a number"):
        p.speed_units(speed)


def test_huge_finite_wheel_speeds_saturate_instead_of_overflowing():
    assert (p.speed_units(1e308), p.speed_units(-1e308)) == (127, -128)
    assert [p.speed_units(k * p.RAD_S_PER_UNIT) for k in (-200, -128, -3, 0, 3, 127, 200)] == [
        -128, -128, -3, 0, 3, 127, 127,
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("call", "args"),
    [
        (p.encode, (C.SET_SPEED_1, 3.5)),
        (p.encode, (0x7F,)),
        (p.speed_byte, (2.5, 1)),
        (p.speed_byte, (math.nan, 0)),
        (p.decode_reply, (C.SET_MODE, b"\x00")),
    ],
)
def test_values_the_protocol_cannot_carry_raise_the_typed_error(call, args):
    with pytest.raises(EncoderUsageError):
        call(*args)


def test_the_reply_buffer_never_holds_more_than_the_pending_reply():
    reader = p.ReplyReader()
    reader.request(C.GET_VOLTS, 0.0)
    reader.receive_data(b"\x18" + bytes(100_000), 0.01)
    assert reader.buffered == 1
    assert reader.rejected == {"excess": 100_000}
    assert reader.next_reply().value == 0x18  # type: ignore[union-attr]
    reader.discard(extra=5)  # flushed from the port unread: received, so fed, and rejected
    assert reader.rejected["flushed"] == 5
    assert reader.bytes_fed == reader.bytes_decoded + reader.buffered + reader.rejected_bytes
