"""Request framing, both roles (§2.1): the host's encoders and the device's `RequestDecoder`."""

from __future__ import annotations

import struct
from collections import Counter

from dcl_hil.drivers.rplidar._checksum import checksum
from dcl_hil.drivers.rplidar._constants import MAX_MOTOR_PWM, REQUEST_TIMEOUT_S, SYNC, Command
from dcl_hil.drivers.rplidar._values import Request
from dcl_hil.drivers.rplidar.errors import LocalProtocolError


def encode_request(cmd: int, payload: bytes | None = None) -> bytes:
    """A request frame. Payload (possibly empty) iff bit 7 of `cmd` is set."""
    cmd = int(cmd)
    if not 0 <= cmd <= 0xFF:
        raise LocalProtocolError(f"command byte must be 0..255, got {cmd!r}")
    if cmd & 0x80:
        body = bytes(payload or b"")
        if len(body) > 255:
            raise LocalProtocolError(f"payload of {len(body)} bytes exceeds 255")
        frame = bytes([SYNC, cmd, len(body)]) + body
        return frame + bytes([checksum(frame)])
    if payload:
        raise LocalProtocolError(f"command 0x{cmd:02X} carries no payload (bit 7 clear)")
    return bytes([SYNC, cmd])


def _pack(what: str, fmt: str, *values: int) -> bytes:
    """`struct.pack`, with a field out of range reported as the caller's mistake."""
    try:
        return struct.pack(fmt, *values)
    except struct.error as exc:
        raise LocalProtocolError(f"{what} {values!r} do not fit the request ({exc})") from exc


def encode_express_scan(working_mode: int, working_flags: int = 0, param: int = 0) -> bytes:
    """EXPRESS_SCAN with its mandatory 5-byte payload (§3.5)."""
    fields = _pack("EXPRESS_SCAN mode, flags, param", "<BHH", working_mode, working_flags, param)
    return encode_request(Command.EXPRESS_SCAN, fields)


def encode_lidar_conf(conf_type: int, mode_id: int | None = None) -> bytes:
    """GET_LIDAR_CONF: u32 type, plus u16 mode id for the per-mode sub-types (§3.9)."""
    if mode_id is None:
        return encode_request(Command.GET_LIDAR_CONF, _pack("GET_LIDAR_CONF type", "<I", conf_type))
    payload = _pack("GET_LIDAR_CONF type, mode id", "<IH", conf_type, mode_id)
    return encode_request(Command.GET_LIDAR_CONF, payload)


def encode_motor_pwm(pwm: int) -> bytes:
    """SET_MOTOR_PWM, duty 0..1023 (§3.10)."""
    if not 0 <= int(pwm) <= MAX_MOTOR_PWM:
        raise LocalProtocolError(f"motor PWM must be 0..{MAX_MOTOR_PWM}, got {pwm!r}")
    return encode_request(Command.SET_MOTOR_PWM, _pack("motor PWM", "<H", int(pwm)))


def encode_acc_board_flag() -> bytes:
    """GET_ACC_BOARD_FLAG with its reserved u32 = 0 (§3.10)."""
    return encode_request(Command.GET_ACC_BOARD_FLAG, b"\0\0\0\0")


class RequestDecoder:
    """Device-side request framing: hunts 0xA5, frames by bit 7 of cmd, checks the XOR.

    Bad checksums are dropped silently (the [OPEN] choice of §7.4); a partial request older than
    `timeout` seconds when more bytes arrive is discarded. Rejected bytes are counted by reason.
    """

    def __init__(self, timeout: float = REQUEST_TIMEOUT_S) -> None:
        self.timeout = timeout
        self._buf = bytearray()
        self._started = 0.0
        self.rejected: Counter[str] = Counter()
        self.bytes_fed = 0
        self.bytes_decoded = 0  # bytes of the requests returned

    @property
    def buffered(self) -> int:
        """Bytes of a partial request (at most 3 + 255 + 1: one frame)."""
        return len(self._buf)

    def reset(self) -> None:
        if self._buf:
            self.rejected["discarded"] += len(self._buf)
        self._buf.clear()

    def feed(self, data: bytes, t: float) -> list[Request]:
        if self._buf and t - self._started > self.timeout:
            self.rejected["request_timeout"] += len(self._buf)
            self._buf.clear()
        if not self._buf:
            self._started = t
        self.bytes_fed += len(data)
        self._buf += data
        out: list[Request] = []
        buf, pos = self._buf, 0
        while pos < len(buf):
            if buf[pos] != SYNC:
                skip = buf.find(SYNC, pos)
                skip = len(buf) if skip < 0 else skip
                self.rejected["request_hunt"] += skip - pos
                pos = skip
                continue
            if len(buf) - pos < 2:
                break
            cmd = buf[pos + 1]
            if not cmd & 0x80:
                out.append(Request(cmd, b"", t))
                self.bytes_decoded += 2
                pos += 2
                continue
            if len(buf) - pos < 3 or len(buf) - pos < 4 + buf[pos + 2]:
                break
            frame = bytes(buf[pos : pos + 4 + buf[pos + 2]])
            pos += len(frame)
            if checksum(frame[:-1]) != frame[-1]:
                self.rejected["request_checksum"] += len(frame)
                continue
            out.append(Request(cmd, frame[3:-1], t))
            self.bytes_decoded += len(frame)
        if pos:
            del buf[:pos]
            self._started = t  # a partial request left now started arriving in this feed
        return out
