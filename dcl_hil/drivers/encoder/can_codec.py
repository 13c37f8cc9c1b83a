"""WHEEL_TICKS (0x120, 6 Hz) and WHEEL_STATUS (0x121, 1 Hz) through cantools and the shipped DBC.

The DBC (`wheel_ticks.dbc`, next to this file) is the only description of the layout: the node mock
encodes with it and the driver decodes with it, so no bytes are packed by hand anywhere. Counts are
the low 24 bits of the node's wider counters in a signed view (`wrap_int24`, applied before
encoding: cantools refuses values outside ±2**23).
"""

from __future__ import annotations

import functools
import pathlib
from dataclasses import dataclass

import can
import cantools

from dcl_hil.drivers.encoder.errors import MalformedFrame

DBC_PATH = pathlib.Path(__file__).with_name("wheel_ticks.dbc")
TICKS_ID = 0x120
STATUS_ID = 0x121
INT24_MOD = 1 << 24
LATCH_AGE_MAX_MS = 127.5  # saturated latch_age: "≥ 127.5 ms"
SUPPLY_MAX_V = 51.0
FLAG_LEFT_FAULT, FLAG_RIGHT_FAULT, FLAG_COUNTER_RESET, FLAG_TX_OVERFLOW = 0x01, 0x02, 0x04, 0x08


@functools.lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    """The shipped DBC, loaded once."""
    return cantools.database.load_file(str(DBC_PATH))


def wrap_int24(count: int) -> int:
    """Low 24 bits of a counter, as the signed value the frame carries."""
    return ((count + (1 << 23)) % INT24_MOD) - (1 << 23)


@dataclass(frozen=True, slots=True)
class TicksFrame:
    """A decoded WHEEL_TICKS; `latch_age` in seconds (0.5 ms resolution, 127.5 ms = saturated)."""

    left: int
    right: int
    seq: int
    latch_age: float


@dataclass(frozen=True, slots=True)
class StatusFrame:
    """A decoded WHEEL_STATUS; `flags` is the error byte (bit0 left, bit1 right encoder fault,
    bit2 counter reset since boot (sticky), bit3 TX overflow)."""

    uptime_ms: int
    flags: int
    supply_voltage: float
    seq: int


def encode_ticks(
    left: int, right: int, seq: int, latch_age: float, timestamp: float = 0.0
) -> can.Message:
    """A WHEEL_TICKS frame; counts are wrapped to 24 bits, latch_age [s] saturates at 127.5 ms."""
    age_ms = min(LATCH_AGE_MAX_MS, max(0.0, latch_age * 1e3))
    msg = database().get_message_by_frame_id(TICKS_ID)
    data = msg.encode(
        {
            "left_count": wrap_int24(left),
            "right_count": wrap_int24(right),
            "seq": seq % 256,
            "latch_age": age_ms,
        }
    )
    return can.Message(
        timestamp=timestamp, arbitration_id=TICKS_ID, data=data, is_extended_id=False
    )


def encode_status(
    uptime_ms: int, flags: int, supply_voltage: float, seq: int, timestamp: float = 0.0
) -> can.Message:
    """A WHEEL_STATUS frame; uptime wraps at 2**32 ms, voltage is rounded to 0.2 V (0–51 V)."""
    msg = database().get_message_by_frame_id(STATUS_ID)
    data = msg.encode(
        {
            "uptime_ms": uptime_ms % (1 << 32),
            "err_left_encoder": flags & 1,
            "err_right_encoder": (flags >> 1) & 1,
            "err_counter_reset": (flags >> 2) & 1,
            "err_tx_overflow": (flags >> 3) & 1,
            "supply_voltage": min(SUPPLY_MAX_V, max(0.0, supply_voltage)),
            "seq": seq % 256,
            "reserved": 0,
        }
    )
    return can.Message(
        timestamp=timestamp, arbitration_id=STATUS_ID, data=data, is_extended_id=False
    )


def decode(arbitration_id: int, data: bytes) -> TicksFrame | StatusFrame | None:
    """Decode one of our frames; None for other IDs. Raises MalformedFrame (a ValueError) for a
    payload that is not 8 bytes (any 8 bytes decode: every signal takes all its raw values)."""
    if arbitration_id not in (TICKS_ID, STATUS_ID):
        return None
    if len(data) != 8:
        raise MalformedFrame(
            f"frame 0x{arbitration_id:03X} needs 8 data bytes, got {len(data)}: "
            f"{bytes(data).hex(' ')!r}"
        )
    s = database().get_message_by_frame_id(arbitration_id).decode(bytes(data))
    if arbitration_id == TICKS_ID:
        return TicksFrame(s["left_count"], s["right_count"], s["seq"], s["latch_age"] * 1e-3)
    flags = (
        s["err_left_encoder"]
        | s["err_right_encoder"] << 1
        | s["err_counter_reset"] << 2
        | s["err_tx_overflow"] << 3
    )
    return StatusFrame(s["uptime_ms"], flags, s["supply_voltage"], s["seq"])
