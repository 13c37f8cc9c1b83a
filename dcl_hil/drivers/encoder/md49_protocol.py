"""The MD49 serial protocol as a sans-I/O codec, shared by the host driver and the board mock.

Every command is `0x00` (sync) + command byte [+ one data byte]; GET commands get a fixed-length
reply with no sync, no length and no checksum, SET commands get nothing. So the only framing a host
has is the reply length of the command it sent: that table (`REPLY_LENGTH`) lives here and nowhere
else. Counters are int32 big-endian and wrap modulo 2**32.

- `CommandParser` (board side) turns host bytes into `CommandEvent`s. It never resynchronises on
  0x00 inside a frame (0x00 is a legal data byte).
- `ReplyReader` (host side) pairs the bytes that come back with the one outstanding request; bytes
  with no request outstanding, and the partial reply of an abandoned request, are counted, never
  decoded.

Both account for every byte as the lidar decoder does: `bytes_fed == bytes_decoded + buffered +
rejected_bytes` after every call, with `rejected` saying why (a `Counter` keyed by reason). Values
the protocol cannot carry raise `EncoderUsageError` (a `ValueError`) naming the value.
"""

from __future__ import annotations

import enum
import math
import operator
import struct
from collections import Counter
from dataclasses import dataclass

from dcl_hil.drivers.encoder.errors import EncoderUsageError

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


def command_of(value: int) -> Command:
    """`value` as a `Command`; EncoderUsageError (listing the table) for any other byte."""
    try:
        return Command(value)
    except ValueError:
        known = ", ".join(f"0x{c:02X}" for c in Command)
        raise EncoderUsageError(f"{value!r} is not an MD49 command; known: {known}") from None


def _integer(value: object, what: str) -> int:
    """`value` as an int (bool and numpy ints included); floats and the rest are refused."""
    try:
        return operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise EncoderUsageError(f"{what} must be an integer, got {value!r}") from None


def encode(command: Command, data: int | None = None) -> bytes:
    """The bytes a host sends for `command` (`data` only for the four SETs that take a byte)."""
    command = command_of(command)
    if command in WITH_DATA:
        byte = None if data is None else _integer(data, f"{command.name} data")
        if byte is None or not 0 <= byte <= 0xFF:
            raise EncoderUsageError(f"{command.name} needs one data byte 0..255, got {data!r}")
        return bytes((SYNC, command, byte))
    if data is not None:
        raise EncoderUsageError(f"{command.name} takes no data byte, got {data!r}")
    return bytes((SYNC, command))


def speed_byte(value: int, mode: int) -> int:
    """Wire byte of a speed/turn `value` in `mode` (0/2: 0..255 with 128 stop; 1/3: -128..127)."""
    value = _integer(value, "MD49 speed")
    low, high = (-128, 127) if mode in SIGNED_MODES else (0, 255)
    if not low <= value <= high:
        raise EncoderUsageError(f"speed {value!r} outside {low}..{high} for mode {mode}")
    return value & 0xFF


# With the regulator on, full command (±127 from stop) asks the EMG49's rated 122 rpm at the
# output shaft [DOC]; the host's inverse of that scale turns wheel speeds into speed commands.
RATED_RPM = 122.0
FULL_COMMAND = 127
RAD_S_PER_UNIT = RATED_RPM * 2.0 * math.pi / 60.0 / FULL_COMMAND


def speed_units(wheel_rad_s: float) -> int:
    """Signed speed command (mode 1 value, stop = 0) for an output-shaft speed, saturated.

    A finite speed beyond full (1e300 included) saturates; NaN or ±inf is no speed at all and
    raises `EncoderUsageError`, so the caller decides (the node stops the motors and counts it).
    """
    if not math.isfinite(wheel_rad_s):
        raise EncoderUsageError(
            f"MD49 speed command: wheel speed {wheel_rad_s!r} rad/s is not a number; check the "
            f"velocity command (v, w) and the wheel radius / track width that convert it"
        )
    units = wheel_rad_s / RAD_S_PER_UNIT  # may overflow to ±inf: saturate before rounding
    if units >= FULL_COMMAND:
        return FULL_COMMAND
    if units <= -128:
        return -128
    return round(units)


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
    command = command_of(command)
    if command is Command.GET_ENCODERS:
        left, right = value  # type: ignore[misc]
        return struct.pack(">ii", wrap_int32(left), wrap_int32(right))
    if command in (Command.GET_ENCODER_1, Command.GET_ENCODER_2):
        return struct.pack(">i", wrap_int32(int(value)))  # type: ignore[arg-type]
    if command is Command.GET_VI:
        return bytes(int(v) & 0xFF for v in value)  # type: ignore[union-attr]
    if command not in REPLY_LENGTH:
        raise EncoderUsageError(f"{command.name} has no reply")
    return bytes((int(value) & 0xFF,))  # type: ignore[arg-type]


def decode_reply(command: Command, data: bytes) -> int | tuple[int, ...]:
    """Host side: the value of a complete reply (`>i`/`>ii` for counts; raw bytes otherwise).

    Counts are decoded as signed big-endian int32 (980 is `00 00 03 D4`, never -44); GET VI gives
    (volts, current 1, current 2); every other GET gives its one raw byte.
    """
    command = command_of(command)
    expected = REPLY_LENGTH.get(command)
    if expected is None:
        raise EncoderUsageError(f"{command.name} gets no reply; nothing to decode")
    if len(data) != expected:
        raise EncoderUsageError(f"{command.name} reply needs {expected} bytes, got {len(data)}")
    if command is Command.GET_ENCODERS:
        return struct.unpack(">ii", data)
    if command in (Command.GET_ENCODER_1, Command.GET_ENCODER_2):
        return struct.unpack(">i", data)[0]
    if command is Command.GET_VI:
        return tuple(data)
    return data[0]


# -- accounting shared by both roles ----------------------------------------------------------


class _Accounting:
    """Byte accounting: `bytes_fed == bytes_decoded + buffered + rejected_bytes` at all times."""

    def __init__(self) -> None:
        self.bytes_fed = 0
        self.bytes_decoded = 0
        self.rejected_bytes = 0
        self.rejected: Counter[str] = Counter()

    def _reject(self, reason: str, n: int) -> None:
        if n:
            self.rejected[reason] += n
            self.rejected_bytes += n


# -- board side ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CommandEvent:
    """One complete host command; `index` is the position of its last byte in the fed chunk."""

    command: Command
    data: int | None
    index: int


class CommandParser(_Accounting):
    """Host bytes → commands, by the state machine WAIT_SYNC → WAIT_CMD → (WAIT_DATA).

    `commands` counts complete commands. Rejection reasons: `hunt` (a byte between frames that is
    not a sync), `repeated_sync` (a sync followed by another sync: the later one opens the frame),
    `unknown_command` (an unknown command byte and the sync before it), `power_off` (the open
    frame when the board lost power). `buffered` is the open
    frame (sync, command byte): at most 2 bytes.
    """

    _WAIT_SYNC, _WAIT_CMD, _WAIT_DATA = range(3)  # numbered by the bytes of the open frame

    def __init__(self) -> None:
        super().__init__()
        self._state = self._WAIT_SYNC
        self._pending: Command | None = None
        self.commands = 0

    @property
    def buffered(self) -> int:
        return self._state

    def feed(self, data: bytes) -> list[CommandEvent]:
        self.bytes_fed += len(data)
        events: list[CommandEvent] = []
        for index, byte in enumerate(data):
            if self._state == self._WAIT_SYNC:
                if byte == SYNC:
                    self._state = self._WAIT_CMD
                else:
                    self._reject("hunt", 1)
            elif self._state == self._WAIT_CMD:
                if byte == SYNC:
                    self._reject("repeated_sync", 1)  # the new sync opens the frame
                    continue
                command = _COMMANDS.get(byte)
                if command is None:
                    self._reject("unknown_command", 2)
                    self._state = self._WAIT_SYNC
                elif command in WITH_DATA:
                    self._pending = command
                    self._state = self._WAIT_DATA
                else:
                    events.append(CommandEvent(command, None, index))
                    self._complete(2)
            else:  # WAIT_DATA: any byte, 0x00 included, is the data byte
                events.append(CommandEvent(self._pending, byte, index))  # type: ignore[arg-type]
                self._pending = None
                self._complete(3)
        return events

    def power_off(self) -> None:
        """Forget the open frame (the board lost power): its bytes count as `power_off`."""
        self._reject("power_off", self._state)
        self._state, self._pending = self._WAIT_SYNC, None

    def _complete(self, size: int) -> None:
        self.commands += 1
        self.bytes_decoded += size
        self._state = self._WAIT_SYNC


_COMMANDS: dict[int, Command] = {int(c): c for c in Command}


# -- host side ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Reply:
    """A complete reply: the value, when the request was written and when its last byte arrived."""

    command: Command
    value: int | tuple[int, ...]
    t_request: float
    t_arrival: float


class ReplyReader(_Accounting):
    """Host side: match reply bytes to the single outstanding request (the MD49 cannot pipeline).

    `request(command, t)` returns the bytes to write; `receive_data(data, t)` takes what the port
    delivered (`t` = arrival of its last byte); `next_reply()` returns the reply once all its bytes
    are in. `abandon()` gives up on the outstanding request (a timeout): its partial bytes are
    counted as rejected and later bytes, arriving with no request outstanding, are rejected too.
    The buffer never holds more than the pending reply's length.

    Counters: `replies`, `misses`; rejection reasons: `no_request` (nothing outstanding), `excess`
    (past the reply's length: no sync, so they cannot belong to anything), `abandoned` (partial
    reply of a timed-out request), `flushed` (stale bytes dropped from the port unread; they are
    counted in `bytes_fed` too, as the port did receive them).
    """

    def __init__(self) -> None:
        super().__init__()
        self._pending: tuple[Command, float] | None = None
        self._buffer = bytearray()
        self._t_last = float("nan")
        self.replies = 0
        self.misses = 0

    @property
    def pending(self) -> Command | None:
        return None if self._pending is None else self._pending[0]

    @property
    def buffered(self) -> int:
        return len(self._buffer)

    def request(self, command: Command, t: float) -> bytes:
        if self._pending is not None:
            raise RuntimeError(f"{self._pending[0].name} is still outstanding; abandon() it first")
        command = command_of(command)
        if command not in REPLY_LENGTH:
            raise EncoderUsageError(f"{command.name} gets no reply; use encode()")
        self.discard()
        self._pending = (command, t)
        return encode(command)

    def receive_data(self, data: bytes, t: float) -> None:
        self.bytes_fed += len(data)
        if not data:
            return
        if self._pending is None:
            self._reject("no_request", len(data))
            return
        room = REPLY_LENGTH[self._pending[0]] - len(self._buffer)
        if room > 0:
            self._buffer += data[:room]
            self._t_last = t
        self._reject("excess", len(data) - min(room, len(data)))

    def next_reply(self) -> Reply | None:
        if self._pending is None:
            return None
        command, t_request = self._pending
        size = REPLY_LENGTH[command]
        if len(self._buffer) < size:
            return None
        raw = bytes(self._buffer)
        self._buffer.clear()
        self._pending = None
        self.replies += 1
        self.bytes_decoded += size
        return Reply(command, decode_reply(command, raw), t_request, self._t_last)

    def abandon(self) -> None:
        """The outstanding request timed out: count a miss, reject its partial reply."""
        if self._pending is not None:
            self.misses += 1
            self._pending = None
        self._reject("abandoned", len(self._buffer))
        self._buffer.clear()

    def discard(self, extra: int = 0) -> None:
        """Reject buffered bytes plus `extra` bytes flushed from the port unread."""
        self.bytes_fed += extra
        self._reject("flushed", len(self._buffer) + extra)
        self._buffer.clear()
