"""Response framing, both roles (§2.2, §3): descriptors and single responses.

The device role encodes them; the host role (`_decoder.py`) asks `typed_value` for the reading a
single response carries and `stream_kind` for how to decode a multiple-response stream.
"""

from __future__ import annotations

import struct

import numpy as np

from dcl_hil.drivers.rplidar._constants import (
    DESCRIPTOR_LEN,
    MAX_SINGLE_RESPONSE,
    RECORD_LEN,
    SEND_MODE_MULTI,
    SEND_MODE_SINGLE,
    SYNC,
    SYNC2,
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


# what an A2 can answer (§3): the payload length of each single-response type (LIDAR_CONF: at
# least its u32 type echo), and the record length of each scan stream
_SINGLE_LEN = np.full(256, -1, np.int64)
_SINGLE_LEN[[AnswerType.DEVINFO, AnswerType.DEVHEALTH, AnswerType.SAMPLE_RATE]] = [20, 3, 4]
_SINGLE_LEN[[AnswerType.LIDAR_CONF, AnswerType.ACC_BOARD_FLAG]] = [0, 4]
_CONF_MIN_LEN = 4
_STREAM_LEN = np.full(256, -1, np.int64)
_STREAM_LEN[list(RECORD_LEN)] = list(RECORD_LEN.values())
# rejection reason of a descriptor by problem code (0: an A2 can send it), and bytes it loses
PROBLEMS = (
    None,
    "descriptor_mode",
    "zero_length",
    "oversize",
    "descriptor_type",
    "descriptor_stream",
    "descriptor_length",
)
PROBLEM_SKIP = (0, 1, DESCRIPTOR_LEN, 1, 1, 1, 1)


def descriptor_problems(descriptors: np.ndarray) -> np.ndarray:
    """Problem code (index into `PROBLEMS`) of each row of an (M, 7) array of descriptors.

    Hunting a descriptor in noise finds `A5 5A` anywhere; a descriptor only noise can produce
    (say a 447 MB stream of type 0xA5) must not take the decoder out of the hunt.
    """
    d = descriptors.astype(np.int64)
    word = d[:, 2] | d[:, 3] << 8 | d[:, 4] << 16 | d[:, 5] << 24
    length, mode, dtype = word & 0x3FFFFFFF, word >> 30, d[:, 6]
    single = mode == SEND_MODE_SINGLE
    expected = _SINGLE_LEN[dtype]
    conf = dtype == AnswerType.LIDAR_CONF
    conditions = [
        mode > SEND_MODE_MULTI,
        length == 0,
        single & (length > MAX_SINGLE_RESPONSE),
        single & (expected < 0),
        ~single & (_STREAM_LEN[dtype] != length),
        single & np.where(conf, length < _CONF_MIN_LEN, length != expected),
    ]
    return np.select(conditions, [1, 2, 3, 4, 5, 6], 0)


def stream_kind(dtype: int) -> str:
    """How to decode the records of an accepted stream descriptor: "nodes" or "capsules"."""
    return "nodes" if dtype == AnswerType.MEASUREMENT else "capsules"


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
