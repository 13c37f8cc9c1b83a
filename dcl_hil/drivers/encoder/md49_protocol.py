"""The MD49 serial protocol as a sans-I/O codec, shared by the host driver and the board mock.

Every command is `0x00` (sync) + command byte [+ one data byte]; GET commands get a fixed-length
reply with no sync, no length and no checksum, SET commands get nothing. So the only framing a host
has is the reply length of the command it sent: that table (`REPLY_LENGTH`) lives here and nowhere
else. Counters are int32 big-endian and wrap modulo 2**32.

- `CommandParser` (board side) turns host bytes into `CommandEvent`s. It never resynchronises on
  0x00 inside a frame (0x00 is a legal data byte) and counts every byte it drops.
- `ReplyReader` (host side) pairs the bytes that come back with the one outstanding request; bytes
  with no request outstanding, and the partial reply of an abandoned request, are counted, never
  decoded.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

SYNC = 0x00
INT32_MOD = 1 << 32


class Command(enum.IntEnum):
    GET_SPEED_1 = 0x21
    GET_SPEED_2 = 0x22
    GET_ENCODER_1 = 0x23
    GET_ENCODER_2 = 0x24
    GET_ENCODERS = 0x25
    GET_VOLTS = 0x26
    GET_CURRENT_1 = 0x27
    GET_CURRENT_2 = 0x28
    GET_VERSION = 0x29
    GET_ACCELERATION = 0x2A
    GET_MODE = 0x2B
    GET_VI = 0x2C
    GET_ERROR = 0x2D
    SET_SPEED_1 = 0x31
    SET_SPEED_2_TURN = 0x32
    SET_ACCELERATION = 0x33
    SET_MODE = 0x34
    RESET_ENCODERS = 0x35
    DISABLE_REGULATOR = 0x36
    ENABLE_REGULATOR = 0x37
    DISABLE_TIMEOUT = 0x38
    ENABLE_TIMEOUT = 0x39


# Reply length in bytes of every GET command; SET commands are absent (no reply).
REPLY_LENGTH: dict[Command, int] = {
    Command.GET_SPEED_1: 1,
    Command.GET_SPEED_2: 1,
    Command.GET_ENCODER_1: 4,
    Command.GET_ENCODER_2: 4,
    Command.GET_ENCODERS: 8,
    Command.GET_VOLTS: 1,
    Command.GET_CURRENT_1: 1,
    Command.GET_CURRENT_2: 1,
    Command.GET_VERSION: 1,
    Command.GET_ACCELERATION: 1,
    Command.GET_MODE: 1,
    Command.GET_VI: 3,
    Command.GET_ERROR: 1,
}

# SET commands carrying one data byte after the command byte.
WITH_DATA: frozenset[Command] = frozenset(
    {Command.SET_SPEED_1, Command.SET_SPEED_2_TURN, Command.SET_ACCELERATION, Command.SET_MODE}
)

# Error byte (GET ERROR) bits.
ERR_UNDER_16V = 0x80
ERR_OVER_30V = 0x40
ERR_MOTOR2_SHORT = 0x20
ERR_MOTOR1_SHORT = 0x10
ERR_MOTOR2_TRIP = 0x08
ERR_MOTOR1_TRIP = 0x04

SIGNED_MODES = frozenset({1, 3})
TURN_MODES = frozenset({2, 3})


def request_length(command: Command) -> int:
    """Bytes the host sends for `command`, sync included."""
    return 3 if command in WITH_DATA else 2


def encode(command: Command, data: int | None = None) -> bytes:
    """The bytes a host sends for `command` (`data` only for the four SETs that take a byte)."""
    command = Command(command)
    if command in WITH_DATA:
        if data is None or not 0 <= data <= 0xFF:
            raise ValueError(f"{command.name} needs one data byte 0..255, got {data!r}")
        return bytes((SYNC, command, data))
    if data is not None:
        raise ValueError(f"{command.name} takes no data byte, got {data!r}")
    return bytes((SYNC, command))


def speed_byte(value: int, mode: int) -> int:
    """Wire byte of a speed/turn `value` in `mode` (0/2: 0..255 with 128 stop; 1/3: -128..127)."""
    low, high = (-128, 127) if mode in SIGNED_MODES else (0, 255)
    if not low <= value <= high:
        raise ValueError(f"speed {value!r} outside {low}..{high} for mode {mode}")
    return value & 0xFF


# With the regulator on, full command (±127 from stop) asks the EMG49's rated 122 rpm at the
# output shaft [DOC]; the host's inverse of that scale turns wheel speeds into speed commands.
RATED_RPM = 122.0
FULL_COMMAND = 127
RAD_S_PER_UNIT = RATED_RPM * 2.0 * math.pi / 60.0 / FULL_COMMAND


def speed_units(wheel_rad_s: float) -> int:
    """Signed speed command (mode 1 value, stop = 0) for an output-shaft speed, saturated."""
    return max(-128, min(FULL_COMMAND, round(wheel_rad_s / RAD_S_PER_UNIT)))


def speed_value(byte: int, mode: int) -> int:
    """Inverse of `speed_byte`: the mode's own reading of a speed/turn byte."""
    return byte - 256 if mode in SIGNED_MODES and byte >= 128 else byte


def signed_speed(byte: int, mode: int) -> int:
    """A speed/turn byte as signed units relative to stop (-128..127) in any mode."""
    return speed_value(byte, mode) if mode in SIGNED_MODES else byte - 128


def stop_byte(mode: int) -> int:
    """The speed byte meaning stop in `mode`."""
    return 0 if mode in SIGNED_MODES else 128


def wrap_int32(count: int) -> int:
    """A counter value as the board's int32 register holds it (two's complement wrap)."""
    return ((count + (1 << 31)) % INT32_MOD) - (1 << 31)


def encode_reply(command: Command, value: int | tuple[int, ...]) -> bytes:
    """Board side: the reply bytes for a GET `command` (counts wrap to int32 here)."""
    command = Command(command)
    if command is Command.GET_ENCODERS:
        left, right = value  # type: ignore[misc]
        return struct.pack(">ii", wrap_int32(left), wrap_int32(right))
    if command in (Command.GET_ENCODER_1, Command.GET_ENCODER_2):
        return struct.pack(">i", wrap_int32(int(value)))  # type: ignore[arg-type]
    if command is Command.GET_VI:
        return bytes(int(v) & 0xFF for v in value)  # type: ignore[union-attr]
    if command not in REPLY_LENGTH:
        raise ValueError(f"{command.name} has no reply")
    return bytes((int(value) & 0xFF,))  # type: ignore[arg-type]


def decode_reply(command: Command, data: bytes) -> int | tuple[int, ...]:
    """Host side: the value of a complete reply (`>i`/`>ii` for counts; raw bytes otherwise).

    Counts are decoded as signed big-endian int32 (980 is `00 00 03 D4`, never -44); GET VI gives
    (volts, current 1, current 2); every other GET gives its one raw byte.
    """
    expected = REPLY_LENGTH[command]
    if len(data) != expected:
        raise ValueError(f"{command.name} reply needs {expected} bytes, got {len(data)}")
    if command is Command.GET_ENCODERS:
        return struct.unpack(">ii", data)
    if command in (Command.GET_ENCODER_1, Command.GET_ENCODER_2):
        return struct.unpack(">i", data)[0]
    if command is Command.GET_VI:
        return tuple(data)
    return data[0]


# -- board side ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CommandEvent:
    """One complete host command; `index` is the position of its last byte in the fed chunk."""

    command: Command
    data: int | None
    index: int


class CommandParser:
    """Host bytes → commands, by the state machine WAIT_SYNC → WAIT_CMD → (WAIT_DATA).

    Counters: `dropped` bytes outside a frame (not a sync), `unknown` command bytes (dropped with
    their frame), `commands` complete commands.
    """

    _WAIT_SYNC, _WAIT_CMD, _WAIT_DATA = range(3)

    def __init__(self) -> None:
        self._state = self._WAIT_SYNC
        self._pending: Command | None = None
        self.dropped = 0
        self.unknown = 0
        self.commands = 0

    def feed(self, data: bytes) -> list[CommandEvent]:
        events: list[CommandEvent] = []
        for index, byte in enumerate(data):
            if self._state == self._WAIT_SYNC:
                if byte == SYNC:
                    self._state = self._WAIT_CMD
                else:
                    self.dropped += 1
            elif self._state == self._WAIT_CMD:
                if byte == SYNC:
                    continue  # repeated sync
                try:
                    command = Command(byte)
                except ValueError:
                    self.unknown += 1
                    self._state = self._WAIT_SYNC
                    continue
                if command in WITH_DATA:
                    self._pending = command
                    self._state = self._WAIT_DATA
                else:
                    events.append(CommandEvent(command, None, index))
                    self.commands += 1
                    self._state = self._WAIT_SYNC
            else:  # WAIT_DATA: any byte, 0x00 included, is the data byte
                assert self._pending is not None
                events.append(CommandEvent(self._pending, byte, index))
                self.commands += 1
                self._pending = None
                self._state = self._WAIT_SYNC
        return events


# -- host side ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Reply:
    """A complete reply: the value, when the request was written and when its last byte arrived."""

    command: Command
    value: int | tuple[int, ...]
    t_request: float
    t_arrival: float


class ReplyReader:
    """Host side: match reply bytes to the single outstanding request (the MD49 cannot pipeline).

    `request(command, t)` returns the bytes to write; `receive_data(data, t)` takes what the port
    delivered (`t` = arrival of its last byte); `next_reply()` returns the reply once all its bytes
    are in. `abandon()` gives up on the outstanding request (a timeout): its partial bytes are
    counted as rejected and later bytes, arriving with no request outstanding, are rejected too.
    Counters: `replies`, `misses`, `rejected_bytes`.
    """

    def __init__(self) -> None:
        self._pending: tuple[Command, float] | None = None
        self._buffer = bytearray()
        self._t_last = float("nan")
        self.replies = 0
        self.misses = 0
        self.rejected_bytes = 0

    @property
    def pending(self) -> Command | None:
        return None if self._pending is None else self._pending[0]

    def request(self, command: Command, t: float) -> bytes:
        if self._pending is not None:
            raise RuntimeError(f"{self._pending[0].name} is still outstanding; abandon() it first")
        command = Command(command)
        if command not in REPLY_LENGTH:
            raise ValueError(f"{command.name} gets no reply; use encode()")
        self.discard()
        self._pending = (command, t)
        return encode(command)

    def receive_data(self, data: bytes, t: float) -> None:
        if not data:
            return
        if self._pending is None:
            self.rejected_bytes += len(data)
            return
        self._buffer += data
        self._t_last = t

    def next_reply(self) -> Reply | None:
        if self._pending is None:
            return None
        command, t_request = self._pending
        size = REPLY_LENGTH[command]
        if len(self._buffer) < size:
            return None
        raw = bytes(self._buffer[:size])
        self.rejected_bytes += len(self._buffer) - size  # extra bytes cannot belong to anything
        self._buffer.clear()
        self._pending = None
        self.replies += 1
        return Reply(command, decode_reply(command, raw), t_request, self._t_last)

    def abandon(self) -> None:
        """The outstanding request timed out: count a miss, reject its partial reply."""
        if self._pending is not None:
            self.misses += 1
            self._pending = None
        self.discard()

    def discard(self, extra: int = 0) -> None:
        """Reject buffered bytes plus `extra` bytes flushed from the port unread."""
        self.rejected_bytes += len(self._buffer) + extra
        self._buffer.clear()
