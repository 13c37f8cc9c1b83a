"""The shipped DBC and the codec: reference examples byte for byte, independently loaded."""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder.can_codec import StatusFrame, TicksFrame


@pytest.fixture(scope="module")
def independent_db():
    """A separate cantools load of the shipped file, not the codec's cached one."""
    return cantools.database.load_file(str(can_codec.DBC_PATH))


def test_reference_ticks_examples_are_byte_exact():
    msg = can_codec.encode_ticks(980, -980, 7, 12.5e-3)
    assert bytes(msg.data) == bytes.fromhex("D403002CFCFF0719")
    assert (msg.arbitration_id, msg.is_extended_id, msg.dlc) == (0x120, False, 8)
    msg = can_codec.encode_ticks(-8388608, 8388607, 255, 127.5e-3)
    assert bytes(msg.data) == bytes.fromhex("000080FFFF7FFFFF")


def test_reference_status_example_is_byte_exact():
    flags = can_codec.FLAG_RIGHT_FAULT | can_codec.FLAG_COUNTER_RESET
    msg = can_codec.encode_status(123456, flags, 24.6, 3)
    assert bytes(msg.data) == bytes.fromhex("40E20100067B0300")
    assert (msg.arbitration_id, msg.is_extended_id) == (0x121, False)


def test_frames_decode_identically_with_an_independent_load(independent_db):
    msg = can_codec.encode_ticks(980, -980, 7, 12.5e-3)
    assert independent_db.decode_message(0x120, msg.data) == {
        "left_count": 980,
        "right_count": -980,
        "seq": 7,
        "latch_age": 12.5,
    }
    status = independent_db.decode_message(0x121, bytes.fromhex("40E20100067B0300"))
    assert status["uptime_ms"] == 123456
    assert status["supply_voltage"] == pytest.approx(24.6)
    assert (status["err_right_encoder"], status["err_counter_reset"]) == (1, 1)
    assert independent_db.get_message_by_name("WHEEL_TICKS").cycle_time == 167
    assert independent_db.get_message_by_name("WHEEL_STATUS").cycle_time == 1000


def test_decode_returns_typed_frames():
    assert can_codec.decode(0x120, bytes.fromhex("D403002CFCFF0719")) == TicksFrame(
        980, -980, 7, pytest.approx(12.5e-3)
    )
    status = can_codec.decode(0x121, bytes.fromhex("40E20100067B0300"))
    assert isinstance(status, StatusFrame)
    assert (status.uptime_ms, status.flags, status.seq) == (123456, 0x06, 3)
    assert can_codec.decode(0x7E0, b"\x00" * 8) is None
    with pytest.raises(ValueError):
        can_codec.decode(0x120, b"\x00" * 7)


def test_counts_wrap_to_24_bits_before_encoding(independent_db):
    msg = can_codec.encode_ticks(2**23, -(2**23) - 1, 0, 0.0)
    decoded = independent_db.decode_message(0x120, msg.data)
    assert (decoded["left_count"], decoded["right_count"]) == (-(2**23), 2**23 - 1)


def test_out_of_range_values_are_refused_by_the_dbc(independent_db):
    with pytest.raises(cantools.database.EncodeError):
        independent_db.get_message_by_name("WHEEL_TICKS").encode(
            {"left_count": 2**23, "right_count": 0, "seq": 0, "latch_age": 0}
        )


def test_latch_age_saturates_at_127_5_ms():
    assert can_codec.decode(0x120, can_codec.encode_ticks(0, 0, 0, 1.0).data).latch_age == 0.1275


@given(st.integers(-(2**40), 2**40), st.integers(-(2**40), 2**40), st.integers(0, 1000))
def test_round_trip_keeps_the_low_24_bits(left, right, seq):
    frame = can_codec.decode(0x120, can_codec.encode_ticks(left, right, seq, 0.0).data)
    assert (frame.left - left) % 2**24 == 0
    assert (frame.right - right) % 2**24 == 0
    assert frame.seq == seq % 256
