"""RPLIDAR A2 wire constants (`shared/reference/rplidar-a2-protocol.md`): bytes, sizes, enums.

Every other private module of the codec imports from here, never the other way round.
"""

from __future__ import annotations

import enum

SYNC = 0xA5
SYNC2 = 0x5A
DESCRIPTOR_LEN = 7
NODE_LEN = 5
CAPSULE_LEN = 84
ULTRA_CAPSULE_LEN = 132
MAX_MOTOR_PWM = 1023
DEFAULT_MOTOR_PWM = 660
REQUEST_TIMEOUT_S = 5.0  # a partial request older than this is discarded (§2.1)
MAX_SINGLE_RESPONSE = 1024  # longer single-response descriptors are treated as noise
Q6_FULL = 360 << 6  # 23040
Q16_FULL = 360 << 16


class Command(enum.IntEnum):
    """Request command bytes (§3.1). Bit 7 set means size, payload and checksum follow."""

    STOP = 0x25
    RESET = 0x40
    SCAN = 0x20
    FORCE_SCAN = 0x21
    EXPRESS_SCAN = 0x82
    GET_INFO = 0x50
    GET_HEALTH = 0x52
    GET_SAMPLERATE = 0x59
    GET_LIDAR_CONF = 0x84
    SET_MOTOR_PWM = 0xF0
    GET_ACC_BOARD_FLAG = 0xFF


class AnswerType(enum.IntEnum):
    """Descriptor data-type bytes (§3.1)."""

    DEVINFO = 0x04
    DEVHEALTH = 0x06
    SAMPLE_RATE = 0x15
    LIDAR_CONF = 0x20
    MEASUREMENT = 0x81
    CAPSULED = 0x82
    ULTRA_CAPSULED = 0x84
    ACC_BOARD_FLAG = 0xFF


class ConfType(enum.IntEnum):
    """GET_LIDAR_CONF sub-types (§3.9)."""

    DESIRED_ROT_FREQ = 0x01
    SCAN_MODE_COUNT = 0x70
    SCAN_MODE_US_PER_SAMPLE = 0x71
    SCAN_MODE_MAX_DISTANCE = 0x74
    SCAN_MODE_ANS_TYPE = 0x75
    SCAN_MODE_TYPICAL = 0x7C
    SCAN_MODE_NAME = 0x7F


SEND_MODE_SINGLE = 0
SEND_MODE_MULTI = 1
RECORD_LEN = {
    AnswerType.MEASUREMENT: NODE_LEN,
    AnswerType.CAPSULED: CAPSULE_LEN,
    AnswerType.ULTRA_CAPSULED: ULTRA_CAPSULE_LEN,
}
SAMPLES_PER_RECORD = {
    AnswerType.MEASUREMENT: 1,
    AnswerType.CAPSULED: 32,
    AnswerType.ULTRA_CAPSULED: 96,
}
HEALTH_STATUS = {0: "Good", 1: "Warning", 2: "Error"}

# Requests that are answered with a descriptor (the host decoder resets before them, §2.2).
ANSWERED = frozenset(
    {
        Command.SCAN,
        Command.FORCE_SCAN,
        Command.EXPRESS_SCAN,
        Command.GET_INFO,
        Command.GET_HEALTH,
        Command.GET_SAMPLERATE,
        Command.GET_LIDAR_CONF,
        Command.GET_ACC_BOARD_FLAG,
    }
)
