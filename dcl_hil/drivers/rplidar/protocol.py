"""RPLIDAR A2 wire protocol, sans-I/O, both directions (host and device role).

Byte layouts follow `shared/reference/rplidar-a2-protocol.md` (section numbers below refer to it).
Nothing here touches a port, a clock or a thread: callers pass bytes and the arrival time of their
last byte, and get typed events back; encoders return bytes.

Host role:   `encode_request` / helpers  ->  bytes to send
             `Decoder.feed(data, t)`     ->  Descriptor, DeviceInfo, Health, ..., Nodes events
             `ScanAssembler.push(nodes)` ->  `dcl_hil.samples.Scan` per revolution
Device role: `RequestDecoder.feed(data, t)` -> Request events
             `encode_response`, `encode_nodes`, `encode_capsules`, `encode_ultra_capsules`

Every measurement path yields nodes in the Slamtec SDK's HQ-node convention (§5.5): `sync_flag`
(bit 0 start of revolution, bit 1 its inverse on capsule paths), `quality` (0..255),
`angle_z_q14` (degrees = v·90/16384, clockwise), `dist_mm_q2` (mm = v/4). Decoding is vectorized
over whole buffers with numpy; resynchronization is byte-wise and every byte fed is either
decoded, still buffered, or counted in `Decoder.rejected` by reason.
"""

from __future__ import annotations

import enum
import itertools
import math
import struct
from collections import Counter
from dataclasses import dataclass

import numpy as np

from dcl_hil.drivers.rplidar.errors import LocalProtocolError
from dcl_hil.samples import Scan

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


# --- values ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """GET_INFO payload (§3.6). `serial` is the 16 raw bytes; printed byte 4 (first) first."""

    model: int
    firmware_minor: int
    firmware_major: int
    hardware: int
    serial: bytes

    @property
    def firmware(self) -> tuple[int, int]:
        return (self.firmware_major, self.firmware_minor)

    @property
    def firmware_version(self) -> int:
        """The SDK's `major << 8 | minor`."""
        return self.firmware_major << 8 | self.firmware_minor

    @property
    def serial_hex(self) -> str:
        return self.serial.hex().upper()

    @property
    def model_name(self) -> str:
        return f"A{self.model >> 4}M{self.model & 0xF}"

    def to_bytes(self) -> bytes:
        if len(self.serial) != 16:
            raise LocalProtocolError(f"serial must be 16 bytes, got {len(self.serial)}")
        head = bytes([self.model, self.firmware_minor, self.firmware_major, self.hardware])
        return head + self.serial

    @classmethod
    def from_bytes(cls, data: bytes) -> DeviceInfo:
        return cls(data[0], data[1], data[2], data[3], bytes(data[4:20]))


@dataclass(frozen=True, slots=True)
class Health:
    """GET_HEALTH payload (§3.7): status 0 Good, 1 Warning, 2 Error; code is u16 little-endian."""

    status: int
    error_code: int = 0

    @property
    def status_name(self) -> str:
        return HEALTH_STATUS.get(self.status, f"unknown({self.status})")

    def to_bytes(self) -> bytes:
        return struct.pack("<BH", self.status, self.error_code)

    @classmethod
    def from_bytes(cls, data: bytes) -> Health:
        status, code = struct.unpack("<BH", bytes(data[:3]))
        return cls(status, code)


@dataclass(frozen=True, slots=True)
class SampleRate:
    """GET_SAMPLERATE payload (§3.8): µs per sample in SCAN and in legacy EXPRESS."""

    t_standard_us: int
    t_express_us: int

    def to_bytes(self) -> bytes:
        return struct.pack("<HH", self.t_standard_us, self.t_express_us)

    @classmethod
    def from_bytes(cls, data: bytes) -> SampleRate:
        return cls(*struct.unpack("<HH", bytes(data[:4])))


@dataclass(frozen=True, slots=True)
class ScanMode:
    """One scan mode as GET_LIDAR_CONF enumerates it (§3.9, §6.2)."""

    id: int
    name: str
    us_per_sample: float
    max_distance_m: float
    answer_type: int

    @property
    def sample_period_s(self) -> float:
        return self.us_per_sample * 1e-6


# --- events ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Request:
    """A request frame as the device decoded it."""

    cmd: int
    payload: bytes
    t: float


@dataclass(frozen=True, slots=True)
class Descriptor:
    """Response descriptor (§2.2)."""

    length: int
    send_mode: int
    data_type: int
    t: float


@dataclass(frozen=True, slots=True)
class Response:
    """A single-response payload; `value` is the typed reading where the type is known."""

    data_type: int
    data: bytes
    t: float
    value: DeviceInfo | Health | SampleRate | ConfReply | int | None = None


@dataclass(frozen=True, slots=True)
class ConfReply:
    """GET_LIDAR_CONF reply: echoed type and the value bytes after it."""

    conf_type: int
    data: bytes

    def as_int(self) -> int:
        return int.from_bytes(self.data, "little") if self.data else 0

    def as_name(self) -> str:
        return self.data.split(b"\0", 1)[0].decode("ascii", "replace")


class Nodes:
    """A batch of measurement nodes in the HQ convention, with per-node host times.

    Columns: `sync_flag`, `quality`, `angle_z_q14`, `dist_mm_q2` and `t` (equal-length arrays).
    `restart` asks the assembler to drop its partial revolution first (an S = 1 capsule, §5.1).
    `rejected_bytes` is how many bytes the decoder rejected since the previous batch.
    `records` are the validated wire records these nodes come from: a `NODE_DTYPE` array for
    standard nodes (0x81), or an (M, 84 | 132) uint8 array of the legacy (0x82) or ultra (0x84)
    capsules whose nodes these are (each decoded with the capsule that followed it).
    `starts` lists the nodes with sync bit 0 set (where a revolution begins).

    Small capsule batches (a few capsules, as a fast poll loop gets them) are decoded lazily: the
    stream decoder only finds where revolutions start, and the columns are decoded on first
    access, for all the pending batches of one capsule chain in one vectorized call (the
    assembler does that once per revolution). Treat a batch as read-only.
    """

    __slots__ = (
        "_chain",
        "_cols",
        "_edges",
        "_ends",
        "_n",
        "_pairs",
        "_records",
        "_starts",
        "_t",
        "answer_type",
        "rejected_bytes",
        "restart",
    )

    def __init__(
        self,
        answer_type: int,
        sync_flag: np.ndarray,
        quality: np.ndarray,
        angle_z_q14: np.ndarray,
        dist_mm_q2: np.ndarray,
        t: np.ndarray,
        restart: bool = False,
        rejected_bytes: int = 0,
        records: np.ndarray | None = None,
    ) -> None:
        self.answer_type = answer_type
        self.restart = restart
        self.rejected_bytes = rejected_bytes
        self._cols = (sync_flag, quality, angle_z_q14, dist_mm_q2)
        self._t = t
        self._records = records
        self._n = len(sync_flag)
        self._starts: list[int] | None = None
        self._pairs: np.ndarray | None = None

    @classmethod
    def _lazy(
        cls,
        answer_type: int,
        pairs: np.ndarray,
        edges: list[float],
        ends: list[float],
        starts: list[int],
        chain: tuple[int, int],
        restart: bool,
        rejected_bytes: int,
    ) -> Nodes:
        """Nodes of capsules pairs[:-1], each spread over [edges[i], ends[i]), not yet decoded."""
        self = cls.__new__(cls)
        self.answer_type = answer_type
        self.restart = restart
        self.rejected_bytes = rejected_bytes
        self._cols = None
        self._t = None
        self._records = None
        self._n = (len(pairs) - 1) * SAMPLES_PER_RECORD[answer_type]
        self._starts = starts
        self._pairs, self._edges, self._ends, self._chain = pairs, edges, ends, chain
        return self

    def __len__(self) -> int:
        return self._n

    def _columns(self) -> tuple[np.ndarray, ...]:
        if self._cols is None:
            _materialize([self])
        return self._cols

    @property
    def sync_flag(self) -> np.ndarray:
        return self._columns()[0]

    @property
    def quality(self) -> np.ndarray:
        return self._columns()[1]

    @property
    def angle_z_q14(self) -> np.ndarray:
        return self._columns()[2]

    @property
    def dist_mm_q2(self) -> np.ndarray:
        return self._columns()[3]

    @property
    def t(self) -> np.ndarray:
        self._columns()
        return self._t

    @property
    def records(self) -> np.ndarray | None:
        return self._pairs[:-1] if self._pairs is not None else self._records

    @property
    def starts(self) -> list[int]:
        if self._starts is None:
            self._starts = np.flatnonzero(np.asarray(self.sync_flag) & 1).tolist()
        return self._starts


@dataclass(frozen=True, slots=True, eq=False)
class RawRecords:
    """Records of a multiple-response stream of a type this codec does not decode."""

    data_type: int
    data: bytes
    t: float


Event = Descriptor | Response | Nodes | RawRecords


# --- request framing (§2.1) ------------------------------------------------------------------
def checksum(data: bytes) -> int:
    """XOR of all bytes."""
    return int(np.bitwise_xor.reduce(np.frombuffer(bytes(data), np.uint8))) if data else 0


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


def encode_express_scan(working_mode: int, working_flags: int = 0, param: int = 0) -> bytes:
    """EXPRESS_SCAN with its mandatory 5-byte payload (§3.5)."""
    return encode_request(
        Command.EXPRESS_SCAN, struct.pack("<BHH", working_mode, working_flags, param)
    )


def encode_lidar_conf(conf_type: int, mode_id: int | None = None) -> bytes:
    """GET_LIDAR_CONF: u32 type, plus u16 mode id for the per-mode sub-types (§3.9)."""
    payload = struct.pack("<I", conf_type)
    if mode_id is not None:
        payload += struct.pack("<H", mode_id)
    return encode_request(Command.GET_LIDAR_CONF, payload)


def encode_motor_pwm(pwm: int) -> bytes:
    """SET_MOTOR_PWM, duty 0..1023 (§3.10)."""
    if not 0 <= int(pwm) <= MAX_MOTOR_PWM:
        raise LocalProtocolError(f"motor PWM must be 0..{MAX_MOTOR_PWM}, got {pwm!r}")
    return encode_request(Command.SET_MOTOR_PWM, struct.pack("<H", int(pwm)))


def encode_acc_board_flag() -> bytes:
    """GET_ACC_BOARD_FLAG with its reserved u32 = 0 (§3.10)."""
    return encode_request(Command.GET_ACC_BOARD_FLAG, b"\0\0\0\0")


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
        self._buf += data
        out: list[Request] = []
        buf = self._buf
        while buf:
            if buf[0] != SYNC:
                skip = buf.find(SYNC)
                skip = len(buf) if skip < 0 else skip
                self.rejected["request_hunt"] += skip
                del buf[:skip]
                self._started = t
                continue
            if len(buf) < 2:
                break
            cmd = buf[1]
            if not cmd & 0x80:
                out.append(Request(cmd, b"", t))
                del buf[:2]
                self._started = t
                continue
            if len(buf) < 3 or len(buf) < 4 + buf[2]:
                break
            n = buf[2]
            frame = bytes(buf[: 4 + n])
            del buf[: 4 + n]
            self._started = t
            if checksum(frame[:-1]) != frame[-1]:
                self.rejected["request_checksum"] += len(frame)
                continue
            out.append(Request(cmd, frame[3:-1], t))
        return out


# --- responses, device role (§2.2, §3) -------------------------------------------------------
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


# --- shared numeric models (§5.3, §5.4) ------------------------------------------------------
_VBS_SCALED = np.array([3328, 1792, 1280, 512, 0], np.int64)
_VBS_TARGET = np.array([16384, 4096, 2048, 512, 0], np.int64)
_VBS_LEVEL = np.array([4, 3, 2, 1, 0], np.int64)


def _vbs_decode_formula(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    idx = np.argmax(v[..., None] >= _VBS_SCALED, axis=-1)
    level = _VBS_LEVEL[idx]
    return _VBS_TARGET[idx] + ((v - _VBS_SCALED[idx]) << level), level


_VBS_DIST, _VBS_LVL = _vbs_decode_formula(np.arange(4096, dtype=np.int64))


def vbs_decode(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Variable-bit-scale major (12 bits) -> (distance mm, level), by table."""
    v = np.asarray(v, np.int64) & 0xFFF
    return _VBS_DIST[v], _VBS_LVL[v]


def _vbs_encode_formula(d: np.ndarray) -> np.ndarray:
    idx = np.argmax(d[..., None] >= _VBS_TARGET, axis=-1)
    v = _VBS_SCALED[idx] + ((d - _VBS_TARGET[idx]) >> _VBS_LEVEL[idx])
    return np.minimum(v, 4095)


# every distance from 28656 mm on encodes to 4095, so this table covers all d >= 0
_VBS_ENC = _vbs_encode_formula(np.arange(28657, dtype=np.int64))


def vbs_encode(d_mm: np.ndarray) -> np.ndarray:
    """Distance mm -> 12-bit VBS value, flooring to the level's resolution ([OPEN] §5.3)."""
    d = np.asarray(d_mm, np.int64)
    if d.size and d.min() < 0:
        return _vbs_encode_formula(d)
    return _VBS_ENC[np.minimum(d, len(_VBS_ENC) - 1)]


_OFF_NEAR_Q16 = int(7.5 * 3.1415926535 * 65536 / 180)  # 8578
_OFF_FAR_Q16 = int(8 * 3.1415926535 * 65536 / 180)  # 9150


def _angle_offset_formula(q2: np.ndarray) -> np.ndarray:
    k2 = 98361 // np.maximum(q2, 1)
    off_rad = np.where(q2 < 200, _OFF_NEAR_Q16, _OFF_FAR_Q16 - (k2 << 6) - (k2**3 // 98304))
    return np.trunc(off_rad * 180 / 3.14159265).astype(np.int64)


# k2 = 98361 // q2 is 0 for every q2 above 98361, so a table up to 98362 covers all distances
_OFF_TABLE = _angle_offset_formula(np.arange(98363, dtype=np.int64))
_OFF_TABLE32 = _OFF_TABLE.astype(np.int32)


def angle_offset_q16deg(dist_q2: np.ndarray) -> np.ndarray:
    """The SDK's optical angle offset (Q16 degrees) for ultra capsules, bit-exact (§5.4)."""
    return _OFF_TABLE[np.clip(np.asarray(dist_q2, np.int64), 0, len(_OFF_TABLE) - 1)]


def angle_offset_deg(dist_mm: np.ndarray) -> np.ndarray:
    """The optical offset model in degrees (raw encoder angle − true bearing), float."""
    return angle_offset_q16deg(np.round(np.asarray(dist_mm, float) * 4)) / 65536.0


_Q14_OF_Q6 = (np.arange(Q6_FULL, dtype=np.int64) << 8) // 90


def q6_to_q14(angle_q6: np.ndarray) -> np.ndarray:
    """The SDK's `(angle_q6 << 8) / 90` for angles in [0, 360°), by table."""
    return _Q14_OF_Q6[np.asarray(angle_q6, np.int64) % Q6_FULL]


# --- measurement records, device role (§4, §5.6) ---------------------------------------------
def encode_nodes(
    start: np.ndarray, quality: np.ndarray, angle_q6: np.ndarray, dist_q2: np.ndarray
) -> bytes:
    """Standard 5-byte nodes (§4) for arrays of S flags, quality 0..63, angle Q6, distance Q2."""
    s = np.asarray(start, np.int64) & 1
    q = np.asarray(quality, np.int64) & 0x3F
    a = np.asarray(angle_q6, np.int64) % Q6_FULL
    d = np.asarray(dist_q2, np.int64) & 0xFFFF
    out = np.empty((len(s), NODE_LEN), np.uint8)
    out[:, 0] = s | ((1 - s) << 1) | (q << 2)
    out[:, 1] = ((a & 0x7F) << 1) | 1
    out[:, 2] = a >> 7
    out[:, 3] = d & 0xFF
    out[:, 4] = d >> 8
    return out.tobytes()


def _with_headers(payload: np.ndarray, start_q6: np.ndarray, start_flag: np.ndarray) -> bytes:
    """Capsules from their (M, L) payloads (or one (L,) payload): sync nibbles + checksum,
    start angle and S flag.

    The checksum is the XOR of bytes 2.. of the capsule: of the payload and of the angle word.
    A capsule or two per call (the mock's usual), so the headers are built in Python, and a
    payload's XOR folds its bytes as one integer (a few big-int shifts, no numpy call).
    """
    raw, n = payload.tobytes(), payload.shape[-1]
    top = 8 << max(n - 1, 0).bit_length()  # bits of the payload rounded up to a power of two
    out = []
    for i, (angle, s) in enumerate(zip(start_q6, start_flag, strict=True)):
        body = raw[i * n : (i + 1) * n]
        c, bits = int.from_bytes(body, "little"), top
        while bits > 8:  # fold halves: the low byte ends as the XOR of every byte
            bits >>= 1
            c ^= c >> bits
        w = (int(angle) % Q6_FULL) | (int(s) << 15)  # int(): as astype(int64), truncating
        lo, hi = w & 0xFF, (w >> 8) & 0xFF
        c = (c ^ lo ^ hi) & 0xFF
        out.append(bytes((0xA0 | (c & 0xF), 0x50 | (c >> 4), lo, hi)))
        out.append(body)
    return b"".join(out)


def encode_capsules(
    start_q6: np.ndarray, start_flag: np.ndarray, dist_mm: np.ndarray, dtheta_q3: np.ndarray
) -> bytes:
    """Legacy express capsules (§5.2): M start angles, S flags, (M, 32) distances and dθ."""
    d = np.asarray(dist_mm, np.int64) & 0x3FFF
    dq = np.asarray(dtheta_q3, np.int64) & 0x3F
    m = d.shape[0]
    cab = np.zeros((m, 16, 5), np.uint8)
    w1 = (d[:, 0::2] << 2) | (dq[:, 0::2] >> 4)
    w2 = (d[:, 1::2] << 2) | (dq[:, 1::2] >> 4)
    cab[:, :, 0], cab[:, :, 1] = w1 & 0xFF, w1 >> 8
    cab[:, :, 2], cab[:, :, 3] = w2 & 0xFF, w2 >> 8
    cab[:, :, 4] = (dq[:, 0::2] & 0xF) | ((dq[:, 1::2] & 0xF) << 4)
    return _with_headers(cab.reshape(m, 80), start_q6, start_flag)


def _prediction_fields(delta: np.ndarray, level: int) -> np.ndarray:
    """10-bit field of samples 1/2 at `delta` = distance − base mm: round(delta / 2**level),
    or 0x1FF when that falls outside −511..510 (§5.6)."""
    p = np.rint(delta / (1 << level)).astype(np.int64)
    return np.where((p >= -511) & (p <= 510), p & 0x3FF, 0x1FF)


# Ultra-capsule tables, indexed by distance mm clipped to [0, _ULTRA_CAP] (every distance from
# 28656 mm on has major 4095; every sample from _ULTRA_CAP on predicts out of range from any
# major, as a clipped one does): the major, and _ULTRA_KEY = where the major's level block
# starts in the field tables, minus its base. A field table holds the 10-bit prediction field of
# every level and every delta = sample − base in [-_ULTRA_HALF, _ULTRA_HALF), pre-shifted to its
# place in the word; a sample of 0 (no return) reads as _ULTRA_NO_RETURN, whose deltas are
# invalid at every level. So a prediction is one add and one lookup.
_ULTRA_CAP = 40960  # > 28656 + 8184 (511.5 · 16: the widest valid delta)
_ULTRA_HALF = 45056  # > 16384 + 28656: the most negative delta (a no-return sample)
_ULTRA_NO_RETURN = -16384
_ULTRA_MAJOR = vbs_encode(np.arange(_ULTRA_CAP + 1)).astype("<u4")  # (words are LE on the wire)
_base, _level = vbs_decode(_ULTRA_MAJOR)
_ULTRA_KEY = _ULTRA_HALF + _level * (2 * _ULTRA_HALF) - _base
_ULTRA_SAMPLE = np.arange(_ULTRA_CAP + 1)
_ULTRA_SAMPLE[0] = _ULTRA_NO_RETURN
_fields = np.concatenate(
    [_prediction_fields(np.arange(-_ULTRA_HALF, _ULTRA_HALF), lvl) for lvl in range(5)]
).astype("<u4")
_ULTRA_FIELD_1, _ULTRA_FIELD_2 = _fields << 12, _fields << 22
del _base, _level, _fields
_ZERO, _CAP = np.int64(0), np.int64(_ULTRA_CAP)  # numpy scalars: cheaper ufunc calls


def encode_ultra_capsules(
    start_q6: np.ndarray, start_flag: np.ndarray, dist_mm: np.ndarray, next_major_mm: np.ndarray
) -> bytes:
    """Ultra capsules (§5.6): (M, 96) distances; `next_major_mm[i]` is sample 0 of capsule i+1."""
    d = np.asarray(dist_mm, np.int64)
    rows = np.empty((d.shape[0], 97), np.int64)
    rows[:, :96] = d
    rows[:, 96] = next_major_mm
    return encode_ultra_rows(start_q6, start_flag, rows)


def encode_ultra_rows(
    start_q6: np.ndarray, start_flag: np.ndarray, rows: np.ndarray, *, in_range: bool = False
) -> bytes:
    """Ultra capsules from (M, 97) rows: a capsule's 96 distances [mm], then the next one's first
    (or from one (97,) row, the mock's usual: 1-D views and lookups cost less).

    Each 32-bit word holds a major (sample 0 of a triple, VBS) and the predictions of samples 1
    and 2 from it (sample 1 from the next major when this one is 0), 0x1FF when a prediction is
    invalid or its sample is 0. A negative distance encodes as 0 (no return). `in_range`: the
    caller guarantees 0 <= rows <= 40960 (a lidar's own range), so they need no clipping.
    """
    if in_range:
        d = rows
    else:
        d = np.maximum(rows, _ZERO)  # (np.clip costs 3 times more on small arrays)
        np.minimum(d, _CAP, out=d)
    s = _ULTRA_SAMPLE[d]
    major = d[..., 0::3]  # (M, 33): the 32 majors, then the next capsule's first
    m0 = major[..., :-1]
    ref1 = np.where(m0 == 0, major[..., 1:], m0)
    words = _ULTRA_MAJOR[m0]
    words |= _ULTRA_FIELD_1[s[..., 1:96:3] + _ULTRA_KEY[ref1]]
    words |= _ULTRA_FIELD_2[s[..., 2:96:3] + _ULTRA_KEY[major[..., 1:]]]
    return _with_headers(words.view(np.uint8), start_q6, start_flag)  # words: "<u4"


# --- measurement records, host role (§4, §5.2, §5.3) -----------------------------------------
# a standard node seen as fields: b0 = S, !S, quality; w = C | angle_q6 << 1; d = distance_q2
NODE_DTYPE = np.dtype([("b0", "u1"), ("w", "<u2"), ("d", "<u2")])
# per-field lookup tables (the hot path is a few table takes instead of bit arithmetic)
_B = np.arange(256)
_W = np.arange(1 << 16)
_B0_OK = ((_B ^ (_B >> 1)) & 1).astype(bool)  # S != !S
_W_OK = ((_W & 1) == 1) & ((_W >> 1) < Q6_FULL)  # C = 1 and angle < 360°
# sync flag, or 255 where S == !S; HQ angle, or -1 where C = 0 or angle >= 360°
_SYNC_OF_B0 = np.where(_B0_OK, _B & 1, 255).astype(np.uint8)
_Q_OF_B0 = (_B & 0xFC).astype(np.uint8)  # quality << 2, the SDK's HQ quality
_Q14_OF_W = np.where(_W_OK, _Q14_OF_Q6[(_W >> 1) % Q6_FULL], -1).astype(np.int32)
_RAMP = np.arange(1, 1 << 16, dtype=np.float64)


def _node_ok(buf: np.ndarray) -> np.ndarray:
    """Node check bits (S != !S, C = 1, angle < 360°) for a record starting at every position."""
    n = len(buf) - NODE_LEN + 1
    if n <= 0:
        return np.zeros(0, bool)
    w = buf[1 : n + 1].astype(np.uint16) | (buf[2 : n + 2].astype(np.uint16) << 8)
    return _B0_OK[buf[:n]] & _W_OK[w]


def decode_nodes(records: np.ndarray) -> tuple[np.ndarray, ...]:
    """Standard nodes (`NODE_DTYPE` array) -> HQ (sync_flag, quality, angle_z_q14, dist_mm_q2).

    Invalid records show as sync_flag 255 or angle_z_q14 -1 (the stream decoder checks them).
    """
    b0 = records["b0"]
    return (_SYNC_OF_B0[b0], _Q_OF_B0[b0], _Q14_OF_W[records["w"]], records["d"])


_K32 = np.arange(32, dtype=np.int32)
_K96 = np.arange(96, dtype=np.int32)
# HQ angle of a raw Q6 angle in [-360°, 1080°) after the SDK's single wrap (+360° if negative,
# -360° if >= 360°; only corrupt capsule spans get past 720°), indexed by angle_q6 + 23040
_A = np.arange(-Q6_FULL, 3 * Q6_FULL, dtype=np.int64)
_A = np.where(_A < 0, _A + Q6_FULL, np.where(_A >= Q6_FULL, _A - Q6_FULL, _A))
_Q14_WRAP = ((_A << 8) // 90).astype(np.int32)


def _pair_angles(caps: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Q16 raw angle of each sample and the revolution flag, for capsule pairs (i, i+1).

    int32 is enough: the 15-bit start angles (up to 512°) keep acc within ±2^27.
    """
    sq6 = caps[:, 2].astype(np.int32) | ((caps[:, 3] & 0x7F).astype(np.int32) << 8)
    a0 = sq6[:-1] << 2
    span = (sq6[1:] << 2) - a0
    span += (span < 0) * (360 << 8)
    step = ((span << 3) if n == 32 else (span << 3) // 3)[:, None]
    acc = (a0 << 8)[:, None] + (_K32 if n == 32 else _K96)[None, :] * step
    newrev = ((acc + step) % Q16_FULL) < step  # the SDK test, evaluated before advancing
    return acc, newrev


def _hq(angle_q6: np.ndarray, newrev: np.ndarray, dist_q2: np.ndarray) -> tuple[np.ndarray, ...]:
    sync = 2 - newrev.view(np.uint8)  # 1 on a new revolution, else 2
    quality = (dist_q2 != 0) * np.uint8(188)
    return sync, quality, _Q14_WRAP[angle_q6 + Q6_FULL], dist_q2


def decode_capsule_pairs(caps: np.ndarray) -> tuple[np.ndarray, ...]:
    """(M+1, 84) consecutive legacy capsules -> HQ node arrays (M, 32) for capsules 0..M-1."""
    acc, newrev = _pair_angles(caps, 32)
    cab = caps[:-1, 4:].reshape(-1, 16, 5).astype(np.int64)
    w1 = cab[:, :, 0] | (cab[:, :, 1] << 8)
    w2 = cab[:, :, 2] | (cab[:, :, 3] << 8)
    m = cab.shape[0]
    dist = np.empty((m, 32), np.int64)
    dq3 = np.empty((m, 32), np.int64)
    dist[:, 0::2], dist[:, 1::2] = w1 & 0xFFFC, w2 & 0xFFFC
    dq3[:, 0::2] = (cab[:, :, 4] & 0xF) | ((w1 & 3) << 4)
    dq3[:, 1::2] = (cab[:, :, 4] >> 4) | ((w2 & 3) << 4)
    return _hq((acc - (dq3 << 13)) >> 10, newrev, dist)


# a 10-bit prediction code as a signed value, and whether it is one (not −512 / +511 = no return)
_P10 = (np.arange(1024, dtype=np.int64) ^ 0x200) - 0x200
_P10_OK = (_P10 != -512) & (_P10 != 511)


def decode_ultra_pairs(caps: np.ndarray) -> tuple[np.ndarray, ...]:
    """(M+1, 132) consecutive ultra capsules -> HQ node arrays (M, 96) for capsules 0..M-1."""
    acc, newrev = _pair_angles(caps, 96)
    m = len(caps) - 1
    words = np.ascontiguousarray(caps[:, 4:]).view("<u4").astype(np.int64)  # (M+1, 32)
    # every major of capsules 0..M-1 and the first of capsule M: major k's successor is k + 1
    majors = (words & 0xFFF).ravel()[: m * 32 + 1]
    dist, level = _VBS_DIST[majors], _VBS_LVL[majors]
    d0, d1 = dist[:-1].reshape(m, 32), dist[1:].reshape(m, 32)
    l0, l1 = level[:-1].reshape(m, 32), level[1:].reshape(m, 32)
    w = words[:-1]
    p1, p2 = (w >> 12) & 0x3FF, w >> 22
    # sample 1 predicts from its own major, or from the next one where its own is 0 (no return)
    own = d0 != 0
    base, lb = np.where(own, d0, d1), np.where(own, l0, l1)
    s1 = np.where(_P10_OK[p1], (((_P10[p1] << lb) + base) << 2) & 0xFFFFFFFF, 0)
    s2 = np.where(_P10_OK[p2], (((_P10[p2] << l1) + d1) << 2) & 0xFFFFFFFF, 0)
    out = np.empty((m, 96), np.int64)
    out[:, 0::3], out[:, 1::3], out[:, 2::3] = d0 << 2, s1, s2
    return _hq((acc - _OFF_TABLE32[np.minimum(out, len(_OFF_TABLE) - 1)]) >> 10, newrev, out)


@dataclass(frozen=True, slots=True)
class HQNode:
    """One node in the Slamtec HQ convention (§5.5)."""

    sync_flag: int
    quality: int
    angle_z_q14: int
    dist_mm_q2: int


def decode_express(prev: bytes, cur: bytes) -> list[HQNode]:
    """Nodes of capsule `prev` (32 for an 84-byte 0x82 capsule, 96 for a 132-byte 0x84 one).

    `cur` is the capsule that followed it, whose start angle closes the interpolation. No
    checksum test here: this is the pair decoder; the stream `Decoder` does the validation.
    """
    if len(prev) != len(cur) or len(prev) not in (CAPSULE_LEN, ULTRA_CAPSULE_LEN):
        raise LocalProtocolError(
            f"need two capsules of 84 or 132 bytes, got {len(prev)} and {len(cur)}"
        )
    caps = np.frombuffer(bytes(prev) + bytes(cur), np.uint8).reshape(2, -1)
    decode = decode_capsule_pairs if len(prev) == CAPSULE_LEN else decode_ultra_pairs
    cols = [c[0] for c in decode(caps)]
    return [HQNode(*map(int, row)) for row in zip(*cols, strict=True)]


# --- the host stream decoder -----------------------------------------------------------------
@dataclass(slots=True)
class _Stream:
    answer_type: int
    record_len: int
    kind: str = "raw"  # "nodes", "capsules" or "raw" (undecoded records)
    prev: np.ndarray | None = None  # last capsule (1, size), waiting for its successor
    prev_t: float = 0.0
    before_t: float | None = None  # arrival of the capsule before `prev`, if contiguous
    resync: bool = False


class Decoder:
    """Host-side response decoder: `feed(data, t)` returns the events completed by `data`.

    `t` is the arrival time of the last byte of `data`; earlier bytes are dated back at
    `byte_time` seconds per byte (10 bits at the line rate), never before the previous feed.
    Call `reset()` when a new request is sent (as the SDK's `exitLoopMode` does): what is
    buffered is counted as "discarded" and the decoder hunts for a descriptor again.

    Rejection reasons: descriptor_hunt, descriptor_mode (reserved send mode), zero_length
    (descriptor of length 0), oversize (single response too long), node_check (S/!S, C or angle),
    capsule_sync (sync nibbles), capsule_checksum, discarded. On a capsule checksum failure only
    the first byte is dropped and the hunt restarts at the next byte (the SDK drops the whole
    capsule, which can skip past a good capsule start after a lost byte).
    """

    def __init__(self, byte_time: float = 10 / 115200) -> None:
        self.byte_time = byte_time
        self.rejected: Counter[str] = Counter()
        self.bytes_fed = 0
        self.bytes_decoded = 0
        self.capsules_unpaired = 0  # validated capsules whose successor never came (no nodes)
        self._buf = bytearray()
        self._stream: _Stream | None = None
        self._restart = False
        self._rejected_since = 0
        self._chain = 0  # capsule chain: changes wherever pairing breaks
        self._seq = 0  # capsule batches emitted
        self._t_prev = float("-inf")
        self._timing = (0.0, 0, 0.0)  # (t, buffer end, t_first) of the current feed

    @property
    def buffered(self) -> int:
        return len(self._buf)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    @property
    def streaming(self) -> int | None:
        """The answer type of the scan stream being decoded, or None."""
        return None if self._stream is None else self._stream.answer_type

    def reset(self) -> None:
        self._reject("discarded", len(self._buf))
        self._buf.clear()
        self._stream = None
        self._restart = False

    def _reject(self, reason: str, n: int) -> None:
        if n:
            self.rejected[reason] += n
            self._rejected_since += n

    def feed(self, data: bytes, t: float) -> list[Event]:
        self.bytes_fed += len(data)
        end = len(self._buf) + len(data)
        self._buf += data
        t_first = max(t - (len(data) - 1) * self.byte_time, self._t_prev)
        self._t_prev = t
        self._timing = (t, end, t_first)
        when = self._when
        events: list[Event] = []
        pos = 0
        buf = self._buf
        while pos < len(buf):
            if self._stream is not None:
                pos = self._decode_stream(pos, when, events)
                break
            j = buf.find(b"\xa5\x5a", pos)
            if j < 0:
                keep = 1 if buf[-1] == SYNC else 0
                self._reject("descriptor_hunt", len(buf) - pos - keep)
                pos = len(buf) - keep
                break
            self._reject("descriptor_hunt", j - pos)
            pos = j
            if len(buf) - pos < DESCRIPTOR_LEN:
                break
            word, dtype = struct.unpack_from("<IB", buf, pos + 2)
            length, mode = word & 0x3FFFFFFF, word >> 30
            if mode > SEND_MODE_MULTI:
                self._reject("descriptor_mode", 1)
                pos += 1
                continue
            if length == 0:
                self._reject("zero_length", DESCRIPTOR_LEN)
                pos += DESCRIPTOR_LEN
                continue
            if mode == SEND_MODE_SINGLE and length > MAX_SINGLE_RESPONSE:
                self._reject("oversize", 1)
                pos += 1
                continue
            if mode == SEND_MODE_SINGLE and len(buf) - pos < DESCRIPTOR_LEN + length:
                break
            d_end = pos + DESCRIPTOR_LEN
            events.append(Descriptor(length, mode, dtype, float(when(d_end))))
            self.bytes_decoded += DESCRIPTOR_LEN
            if mode == SEND_MODE_MULTI:
                self._stream = _Stream(dtype, length, _stream_kind(dtype, length))
                self._chain += 1
                pos = d_end
                continue
            payload = bytes(buf[d_end : d_end + length])
            pos = d_end + length
            self.bytes_decoded += length
            events.append(Response(dtype, payload, float(when(pos)), _typed(dtype, payload)))
        del buf[:pos]
        return events

    def _when(self, pos_end):
        """Arrival time of the record ending at buffer offset(s) `pos_end` (exclusive)."""
        t, end, t_first = self._timing
        return np.maximum(t - (end - np.asarray(pos_end)) * self.byte_time, t_first)

    # -- multiple-response streams ----------------------------------------------------------
    def _decode_stream(self, pos: int, when, events: list[Event]) -> int:
        st = self._stream
        assert st is not None
        if st.kind == "capsules":
            return self._decode_capsule_stream(pos, when, events)
        arr = np.frombuffer(bytes(self._buf), np.uint8)
        if st.kind == "nodes":
            return self._decode_nodes_stream(arr, pos, events)
        n = (len(arr) - pos) // st.record_len * st.record_len
        if n:
            events.append(
                RawRecords(st.answer_type, arr[pos : pos + n].tobytes(), float(when(pos + n)))
            )
            self.bytes_decoded += n
        return pos + n

    def _emit(
        self, events: list[Event], cols: tuple[np.ndarray, ...], t: np.ndarray, records: np.ndarray
    ) -> None:
        st = self._stream
        assert st is not None
        events.append(
            Nodes(
                st.answer_type,
                *cols,
                t=t,
                restart=self._restart,
                rejected_bytes=self._rejected_since,
                records=records,
            )
        )
        self._restart = False
        self._rejected_since = 0

    def _decode_nodes_stream(self, arr: np.ndarray, pos: int, events: list[Event]) -> int:
        st = self._stream
        assert st is not None
        ok: np.ndarray | None = None  # every-position check, only needed to resync
        chunks: list[tuple[np.ndarray, ...]] = []
        ends: list[np.ndarray] = []  # per-record arrival times
        recs: list[np.ndarray] = []
        while pos + NODE_LEN <= len(arr):
            if st.resync:
                ok = _node_ok(arr) if ok is None else ok
                found = self._node_resync(ok, pos, len(arr))
                self._reject("node_check", found[0] - pos)
                pos = found[0]
                if not found[1]:
                    break
                st.resync = False
            n = (len(arr) - pos) // NODE_LEN
            rec = arr[pos : pos + n * NODE_LEN].view(NODE_DTYPE)
            cols = decode_nodes(rec)
            if cols[0].max() < 2 and cols[2].min() >= 0:
                good = n
            else:
                good = int(np.argmin((cols[0] < 2) & (cols[2] >= 0)))
            if good:
                chunks.append(tuple(c[:good] for c in cols) if good < n else cols)
                recs.append(rec[:good])
                ends.append(self._record_times(pos, good))
                pos += good * NODE_LEN
            if good < n:
                self._reject("node_check", 1)
                pos += 1
                st.resync = True
        if chunks:
            if len(chunks) == 1:
                cols, times, records = chunks[0], ends[0], recs[0]
            else:
                cols = tuple(np.concatenate(c) for c in zip(*chunks, strict=True))
                times, records = np.concatenate(ends), np.concatenate(recs)
            self.bytes_decoded += len(times) * NODE_LEN
            self._emit(events, cols, times, records)
        return pos

    def _record_times(self, pos: int, count: int) -> np.ndarray:
        """Arrival times of `count` back-to-back nodes starting at buffer offset `pos`."""
        t, end, t_first = self._timing
        per = NODE_LEN * self.byte_time
        base = t - (end - pos) * self.byte_time
        ramp = _RAMP[:count] if count <= len(_RAMP) else np.arange(1.0, count + 1)
        times = base + per * ramp
        if base + per < t_first:
            np.maximum(times, t_first, out=times)
        return times

    @staticmethod
    def _node_resync(ok: np.ndarray, pos: int, n: int) -> tuple[int, bool]:
        """(position, accepted): the first position whose record and next two records check.

        Not accepted means more data is needed; bytes before the position are rejected.
        """
        for p in np.flatnonzero(ok[pos:]) + pos:
            p = int(p)
            if p + 3 * NODE_LEN > n:
                return p, False
            if ok[p + NODE_LEN] and ok[p + 2 * NODE_LEN]:
                return p, True
        return max(pos, n - NODE_LEN + 1), False

    def _decode_capsule_stream(self, pos: int, when, events: list[Event]) -> int:
        """Validate every complete capsule (resynchronizing on bad ones), then pair them.

        A few capsules (a fast poll loop's share) are checked in Python; larger blocks at once
        with numpy. Both give the same capsules, times and rejections.
        """
        st = self._stream
        assert st is not None
        size = st.record_len
        buf = self._buf
        t, end, t_first = self._timing
        bt = self.byte_time
        # valid blocks (capsules, arrival times, S = 1 rows); None = a gap
        items: list[tuple[np.ndarray, list[float], list[int]] | None] = []
        while pos + size <= len(buf):
            n = (len(buf) - pos) // size
            if n <= _SMALL_BATCH:
                good, reason, starts = _check_capsules(buf, pos, n, size)
                if good:
                    block = np.frombuffer(bytes(buf[pos : pos + good * size]), np.uint8)
                    times = [
                        max(t - (end - q) * bt, t_first)
                        for q in range(pos + size, pos + good * size + 1, size)
                    ]
                    items.append((block.reshape(good, size), times, starts))
            else:
                block = np.frombuffer(bytes(buf[pos : pos + n * size]), np.uint8).reshape(n, size)
                sync_ok = ((block[:, 0] >> 4) == 0xA) & ((block[:, 1] >> 4) == 0x5)
                chk = (block[:, 0] & 0xF) | ((block[:, 1] & 0xF) << 4)
                sum_ok = np.bitwise_xor.reduce(block[:, 2:], axis=1) == chk
                bad = np.flatnonzero(~(sync_ok & sum_ok))
                good = n if len(bad) == 0 else int(bad[0])
                if good:
                    block = block[:good]
                    times = when(pos + size * np.arange(1, good + 1)).tolist()
                    items.append((block, times, np.flatnonzero(block[:, 3] & 0x80).tolist()))
                reason = None
                if good < n:
                    reason = "capsule_checksum" if sync_ok[good] else "capsule_sync"
            self.bytes_decoded += good * size
            pos += good * size
            if reason is not None:
                self._reject(reason, 1)
                pos += 1
                rest = np.frombuffer(bytes(buf[pos:]), np.uint8)
                hit = np.flatnonzero(((rest[:-1] >> 4) == 0xA) & ((rest[1:] >> 4) == 0x5))
                skip = int(hit[0]) if len(hit) else max(0, len(rest) - 1)
                self._reject("capsule_sync", skip)
                pos += skip
                items.append(None)
        if items:
            self._pair(items, events)
        return pos

    def _pair(self, items: list, events: list[Event]) -> None:
        """Decode runs of consecutive capsules; a gap or an S = 1 capsule breaks the pairing."""
        st = self._stream
        assert st is not None
        run: list[np.ndarray] = [] if st.prev is None else [st.prev]  # (k, size) blocks
        run_t: list[float] = [] if st.prev is None else [st.prev_t]  # one arrival per capsule
        before = st.before_t if st.prev is not None else None

        def flush() -> None:
            # Samples of capsule i were measured while capsule i-1 was on its way: spread them
            # over [arrival(i-1), arrival(i)), which keeps point times monotonic.
            nonlocal before
            if not run:
                return
            caps = run[0] if len(run) == 1 else np.concatenate(run)
            if len(run_t) >= 2:
                first = 2 * run_t[0] - run_t[1] if before is None else before
                self._emit_capsules(events, caps, [first, *run_t[:-2]], run_t[:-1])
                before = run_t[-2]
            run[:] = [caps[-1:]]
            del run_t[:-1]

        def drop() -> None:
            nonlocal before
            flush()
            self.capsules_unpaired += len(run_t)
            run.clear()
            run_t.clear()
            before = None
            self._chain += 1

        for item in items:
            if item is None:
                drop()
                continue
            block, tb, starts = item
            if not starts:
                run.append(block)
                run_t.extend(tb)
                continue
            for a, b in itertools.pairwise([0, *starts, len(block)]):
                if a == b:
                    continue
                if block[a, 3] & 0x80:  # S = 1: restart decoding from this capsule (§5.1)
                    drop()
                    self._restart = True
                run.append(block[a:b])
                run_t.extend(tb[a:b])
        flush()
        st.prev, st.prev_t = (run[0], run_t[0]) if run else (None, 0.0)
        st.before_t = before

    def _emit_capsules(
        self, events: list[Event], caps: np.ndarray, edges: list[float], ends: list[float]
    ) -> None:
        """Nodes of caps[:-1]: lazily decoded for a few capsules, at once for a big block."""
        st = self._stream
        assert st is not None
        self._seq += 1
        if len(caps) - 1 > _SMALL_BATCH:
            cols, times = _decode_run(caps, np.array(edges), np.array(ends))
            self._emit(events, cols, times, caps[:-1])
            return
        events.append(
            Nodes._lazy(
                st.answer_type,
                caps,
                edges,
                ends,
                _capsule_starts(caps),
                (self._chain, self._seq),
                self._restart,
                self._rejected_since,
            )
        )
        self._restart = False
        self._rejected_since = 0


_SMALL_BATCH = 4  # at most this many capsules per feed: checked in Python, decoded lazily
_FOLDS = tuple((k, (1 << k) - 1) for k in (1024, 512, 256, 128, 64, 32, 16, 8))


def _check_capsules(buf: bytearray, pos: int, n: int, size: int) -> tuple[int, str | None, list]:
    """(good, reason, S rows): the leading run of valid capsules among `n` at `pos`, why the next
    one failed (None if all passed) and which good ones have S = 1. Same test as the vectorized
    check: sync nibbles A/5, XOR of bytes 2.. equal to the split checksum nibbles."""
    starts = []
    for i in range(n):
        p = pos + i * size
        b0, b1 = buf[p], buf[p + 1]
        if b0 >> 4 != 0xA or b1 >> 4 != 0x5:
            return i, "capsule_sync", starts
        x = int.from_bytes(buf[p + 2 : p + size], "little")
        for k, mask in _FOLDS:  # XOR of all bytes, by folding the integer in halves
            x = (x >> k) ^ (x & mask)
        if x != (b0 & 0xF) | ((b1 & 0xF) << 4):
            return i, "capsule_checksum", starts
        if buf[p + 3] & 0x80:
            starts.append(i)
    return n, None, starts


def _capsule_starts(caps: np.ndarray) -> list[int]:
    """Indices of the nodes of pairs (caps[i], caps[i+1]) whose sync flag is 1, in Python.

    Same integers as `_pair_angles`: node k of a pair starts a revolution when
    (acc_k + step) mod 360° < step, acc_k = a0 + k·step; for step > 0 that is the first k with
    a0 + (k+1)·step >= j·360° for each multiple j passed, none for step <= 0.
    """
    n = 32 if caps.shape[1] == CAPSULE_LEN else 96
    lo, hi = caps[:, 2].tolist(), caps[:, 3].tolist()
    out = []
    for i in range(len(lo) - 1):
        a0 = (lo[i] | (hi[i] & 0x7F) << 8) << 2
        span = ((lo[i + 1] | (hi[i + 1] & 0x7F) << 8) << 2) - a0
        if span < 0:
            span += 360 << 8
        step = (span << 3) if n == 32 else (span << 3) // 3
        if step <= 0:
            continue
        acc0 = a0 << 8
        for j in range((acc0 + step) // Q16_FULL, (acc0 + step * n) // Q16_FULL + 1):
            k = -((acc0 - j * Q16_FULL) // step) - 1  # ceil((j·F − acc0) / step) − 1
            if 0 <= k < n:
                out.append(i * n + k)
    return out


_FRAC = {32: np.arange(32) / 32, 96: np.arange(96) / 96}


def _decode_run(
    caps: np.ndarray, edges: np.ndarray, ends: np.ndarray
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """HQ columns and per-node times of capsules caps[:-1] (each spread over [edge, end))."""
    decode = decode_capsule_pairs if caps.shape[1] == CAPSULE_LEN else decode_ultra_pairs
    n = 32 if caps.shape[1] == CAPSULE_LEN else 96
    cols = tuple(c.ravel() for c in decode(caps))
    span = ends - edges
    return cols, (edges[:, None] + _FRAC[n][None, :] * span[:, None]).ravel()


def _materialize(batches: list[Nodes]) -> None:
    """Decode the lazy batches among `batches`: consecutive batches of one capsule chain share
    their boundary capsule, so each such group is decoded in one call."""
    group: list[Nodes] = []

    def decode() -> None:
        caps = [b._pairs[:-1] for b in group[:-1]] + [group[-1]._pairs]
        edges = [e for b in group for e in b._edges]
        ends = [e for b in group for e in b._ends]
        cols, times = _decode_run(
            caps[0] if len(caps) == 1 else np.concatenate(caps), np.array(edges), np.array(ends)
        )
        off = 0
        for b in group:
            b._cols = tuple(c[off : off + b._n] for c in cols)
            b._t = times[off : off + b._n]
            off += b._n
        group.clear()

    for b in batches:
        if b._cols is not None or (group and b is group[-1]):
            continue
        if group and b._chain != (group[-1]._chain[0], group[-1]._chain[1] + 1):
            decode()
        group.append(b)
    if group:
        decode()


def _stream_kind(dtype: int, length: int) -> str:
    if dtype == AnswerType.MEASUREMENT and length == NODE_LEN:
        return "nodes"
    if (dtype, length) in (
        (AnswerType.CAPSULED, CAPSULE_LEN),
        (AnswerType.ULTRA_CAPSULED, ULTRA_CAPSULE_LEN),
    ):
        return "capsules"
    return "raw"


def _typed(dtype: int, payload: bytes) -> DeviceInfo | Health | SampleRate | ConfReply | int | None:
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


# --- scan assembly ---------------------------------------------------------------------------
class ScanAssembler:
    """Cuts a node stream into revolutions with the SDK's sync-flag rule.

    A node with sync bit 0 set opens a revolution; the nodes gathered before it are published as
    a `Scan` only if they themselves began with a sync node (so the partial first revolution is
    dropped, as in the SDK's `_cachescandata`). A `Nodes` batch with `restart` set (S = 1
    capsule) drops the partial revolution. Angles become REP 103 (CCW, radians in [-π, π)),
    ranges metres (0 = no return); quality stays in the HQ convention (standard nodes: q << 2).
    """

    def __init__(self, mode: str = "", min_points: int = 5) -> None:
        self.mode = mode
        self.min_points = min_points
        self._parts: list[tuple[Nodes, int, int]] = []  # (batch, first, stop) node slices
        self._open = False  # the buffered partial began with a sync node
        self._rejected = 0
        self.scans_dropped = 0

    def clear(self) -> None:
        self._parts.clear()
        self._open = False
        self._rejected = 0

    def push(self, nodes: Nodes) -> list[Scan]:
        if nodes.restart:
            self.clear()
        self._rejected += nodes.rejected_bytes
        out: list[Scan] = []
        prev = 0
        for s in nodes.starts:
            if s > prev:
                self._parts.append((nodes, prev, s))
            scan = self._finish()
            if scan is not None:
                out.append(scan)
            self._open = True
            prev = s
        if prev < len(nodes):
            self._parts.append((nodes, prev, len(nodes)))
        return out

    def _finish(self) -> Scan | None:
        parts, was_open, rejected = self._parts, self._open, self._rejected
        self._parts, self._rejected = [], 0
        if not parts or not was_open:
            return None
        if sum(b - a for _, a, b in parts) < self.min_points:
            self.scans_dropped += 1
            return None
        _materialize([nodes for nodes, _, _ in parts])
        quality, angle_q14, dist_q2, t = (
            np.concatenate([getattr(nodes, name)[a:b] for nodes, a, b in parts])
            for name in ("quality", "angle_z_q14", "dist_mm_q2", "t")
        )
        cw = angle_q14 * (math.pi / 2 / 16384.0)
        angle = (math.pi - cw) % (2 * math.pi) - math.pi
        return Scan(
            stamp=float(t[-1]),
            angle=angle,
            range=dist_q2 / 4000.0,
            quality=quality.astype(np.int64),
            t=t.astype(float),
            mode=self.mode,
            rejected_bytes=rejected,
        )


__all__ = [
    "ANSWERED",
    "NODE_DTYPE",
    "AnswerType",
    "Command",
    "ConfReply",
    "ConfType",
    "Decoder",
    "Descriptor",
    "DeviceInfo",
    "HQNode",
    "Health",
    "Nodes",
    "RawRecords",
    "Request",
    "RequestDecoder",
    "Response",
    "SampleRate",
    "ScanAssembler",
    "ScanMode",
    "angle_offset_deg",
    "angle_offset_q16deg",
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
