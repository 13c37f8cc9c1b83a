"""Response framing, both roles (§2.2, §3): descriptors and single responses.

The device role encodes them; the host role (`_decoder.py`) asks `typed_value` for the reading a
single response carries and `stream_kind` for how to decode a multiple-response stream.
"""

from __future__ import annotations

import struct

from dcl_hil.drivers.rplidar._constants import (
    CAPSULE_LEN,
    NODE_LEN,
    RECORD_LEN,
    SEND_MODE_MULTI,
    SEND_MODE_SINGLE,
    SYNC,
    SYNC2,
    ULTRA_CAPSULE_LEN,
    AnswerType,
)
from dcl_hil.drivers.rplidar._values import ConfReply, DeviceInfo, Health, SampleRate
from dcl_hil.drivers.rplidar.errors import LocalProtocolError


def encode_descriptor(length: int, send_mode: int, data_type: int) -> bytes:
    if not 0 <= length < 1 << 30 or send_mode not in (0, 1, 2, 3):
        raise LocalProtocolError(f"bad descriptor length {length!r} / mode {send_mode!r}")
    word = length | send_mode << 30
    return bytes([SYNC, SYNC2]) + struct.pack("<I", word) + bytes([int(data_type)])


def encode_response(data_type: int, payload: bytes) -> bytes:
    """A single response: descriptor plus its one data packet."""
    return encode_descriptor(len(payload), SEND_MODE_SINGLE, data_type) + bytes(payload)


def encode_stream_descriptor(answer_type: int) -> bytes:
    """Descriptor of a scan stream (multiple response) of the given record type."""
    return encode_descriptor(RECORD_LEN[AnswerType(answer_type)], SEND_MODE_MULTI, answer_type)


def encode_conf_reply(conf_type: int, value: bytes) -> bytes:
    return encode_response(AnswerType.LIDAR_CONF, struct.pack("<I", conf_type) + bytes(value))


def stream_kind(dtype: int, length: int) -> str:
    if dtype == AnswerType.MEASUREMENT and length == NODE_LEN:
        return "nodes"
    if (dtype, length) in (
        (AnswerType.CAPSULED, CAPSULE_LEN),
        (AnswerType.ULTRA_CAPSULED, ULTRA_CAPSULE_LEN),
    ):
        return "capsules"
    return "raw"


def typed_value(
    dtype: int, payload: bytes
) -> DeviceInfo | Health | SampleRate | ConfReply | int | None:
    n = len(payload)
    if dtype == AnswerType.DEVINFO and n == 20:
        return DeviceInfo.from_bytes(payload)
    if dtype == AnswerType.DEVHEALTH and n == 3:
        return Health.from_bytes(payload)
    if dtype == AnswerType.SAMPLE_RATE and n == 4:
        return SampleRate.from_bytes(payload)
    if dtype == AnswerType.LIDAR_CONF and n >= 4:
        return ConfReply(struct.unpack_from("<I", payload)[0], payload[4:])
    if dtype == AnswerType.ACC_BOARD_FLAG and n == 4:
        return struct.unpack("<I", payload)[0]
    return None
