"""RPLIDAR A2 wire protocol, sans-I/O, both directions (host and device role).

Byte layouts follow `shared/reference/rplidar-a2-protocol.md` (section numbers below refer to it).
Nothing here touches a port, a clock or a thread: callers pass bytes and the arrival time of their
last byte, and get typed events back; encoders return bytes.

Host role:   `encode_request` / helpers  ->  bytes to send
             `Decoder.feed(data, t)`     ->  Descriptor, Response, Nodes events
             `ScanAssembler.push(nodes)` ->  `dcl_hil.samples.Scan` per revolution
Device role: `RequestDecoder.feed(data, t)` -> Request events
             `encode_response`, `encode_nodes`, `encode_capsules`, `encode_ultra_capsules`

Every measurement path yields nodes in the Slamtec SDK's HQ-node convention (§5.5): `sync_flag`
(bit 0 start of revolution, bit 1 its inverse on capsule paths), `quality` (0..255),
`angle_z_q14` (degrees = v·90/16384, clockwise), `dist_mm_q2` (mm = v/4). Decoding is vectorized
over whole buffers with numpy; resynchronization is byte-wise and every byte fed is either
decoded, still buffered, or counted in `Decoder.rejected` by reason.

This module only gathers the public names; the pieces live in private modules, each importing
only those before it: `_constants`, `_checksum`, `_values` (values and events), `_requests` and
`_responses` (framing, both roles), `_models` and `_records` (vectorized record codecs), `_nodes`
(the `Nodes` batch), `_decoder` (the host stream decoder), `_assembler` (revolutions).
"""

from __future__ import annotations

from dcl_hil.drivers.rplidar._assembler import ScanAssembler
from dcl_hil.drivers.rplidar._checksum import checksum
from dcl_hil.drivers.rplidar._constants import (
    ANSWERED,
    CAPSULE_LEN,
    DEFAULT_MOTOR_PWM,
    DESCRIPTOR_LEN,
    HEALTH_STATUS,
    MAX_MOTOR_PWM,
    MAX_SINGLE_RESPONSE,
    NODE_LEN,
    Q6_FULL,
    Q16_FULL,
    RECORD_LEN,
    REQUEST_TIMEOUT_S,
    SAMPLES_PER_RECORD,
    SEND_MODE_MULTI,
    SEND_MODE_SINGLE,
    SYNC,
    SYNC2,
    ULTRA_CAPSULE_LEN,
    AnswerType,
    Command,
    ConfType,
)
from dcl_hil.drivers.rplidar._decoder import Decoder, Event
from dcl_hil.drivers.rplidar._models import (
    angle_offset_deg,
    angle_offset_q16deg,
    q6_to_q14,
    vbs_decode,
    vbs_encode,
)
from dcl_hil.drivers.rplidar._nodes import Nodes
from dcl_hil.drivers.rplidar._records import (
    NODE_DTYPE,
    decode_capsule_pairs,
    decode_express,
    decode_nodes,
    decode_ultra_pairs,
    encode_capsules,
    encode_nodes,
    encode_ultra_capsules,
    encode_ultra_rows,
)
from dcl_hil.drivers.rplidar._requests import (
    RequestDecoder,
    encode_acc_board_flag,
    encode_express_scan,
    encode_lidar_conf,
    encode_motor_pwm,
    encode_request,
)
from dcl_hil.drivers.rplidar._responses import (
    encode_conf_reply,
    encode_descriptor,
    encode_response,
    encode_stream_descriptor,
)
from dcl_hil.drivers.rplidar._values import (
    ConfReply,
    Descriptor,
    DeviceInfo,
    Health,
    HQNode,
    Request,
    Response,
    SampleRate,
    ScanMode,
)

__all__ = [
    "ANSWERED",
    "CAPSULE_LEN",
    "DEFAULT_MOTOR_PWM",
    "DESCRIPTOR_LEN",
    "HEALTH_STATUS",
    "MAX_MOTOR_PWM",
    "MAX_SINGLE_RESPONSE",
    "NODE_DTYPE",
    "NODE_LEN",
    "Q6_FULL",
    "Q16_FULL",
    "RECORD_LEN",
    "REQUEST_TIMEOUT_S",
    "SAMPLES_PER_RECORD",
    "SEND_MODE_MULTI",
    "SEND_MODE_SINGLE",
    "SYNC",
    "SYNC2",
    "ULTRA_CAPSULE_LEN",
    "AnswerType",
    "Command",
    "ConfReply",
    "ConfType",
    "Decoder",
    "Descriptor",
    "DeviceInfo",
    "Event",
    "HQNode",
    "Health",
    "Nodes",
    "Request",
    "RequestDecoder",
    "Response",
    "SampleRate",
    "ScanAssembler",
    "ScanMode",
    "angle_offset_deg",
    "angle_offset_q16deg",
    "checksum",
    "decode_capsule_pairs",
    "decode_express",
    "decode_nodes",
    "decode_ultra_pairs",
    "encode_acc_board_flag",
    "encode_capsules",
    "encode_conf_reply",
    "encode_descriptor",
    "encode_express_scan",
    "encode_lidar_conf",
    "encode_motor_pwm",
    "encode_nodes",
    "encode_request",
    "encode_response",
    "encode_stream_descriptor",
    "encode_ultra_capsules",
    "encode_ultra_rows",
    "q6_to_q14",
    "vbs_decode",
    "vbs_encode",
]
