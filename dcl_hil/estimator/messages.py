"""Typed inter-robot messages with one explicit binary layout each (struct, little endian).

Every message starts with the same 18-byte header

    version u8 | type u8 | src u16 | dst u16 | seq u32 | t int64 [ns]

followed by a fixed body (and, for the three row-carrying types, n rows). `to_bytes()` is the
only encoder and `from_bytes()` (or `decode()` for any type) the only decoder; both refuse a wrong
length, version or type with `MessageFormatError`. Bytes on the link are counted as
`len(msg.to_bytes())`.

DCL exchange (Luft 2018 Algorithm 3, estimation.md §2.1), observer i measured robot j at t:
  ObservationNotice  i → j   "send me your belief at t"                      header only
  BeliefSnapshot     j → i   x_j, Σ_jj (upper triangle), σ_ji (3×3), flags   18 scalars
  JointReply         i → j   x_j⁺, Σ_jj⁺ (upper triangle), flags             9 scalars
Exact third-party bookkeeping (`DCL(third_party="exact")`): variable-length extensions, used
only when a participant has third parties (a two-robot team never sends them, so its bytes are
unchanged); each carries a fixed part then n packed rows (numpy structured arrays, no per-row
Python on either end):
  FactorSnapshot     j → i   a BeliefSnapshot + j's pair version with i + one row per factor
                             σ_jk (k ≠ i): id, pair version, flags, σ_jk     163+6 B + 79 B·n
  ThirdPartyUpdate   i → all the pair's T = I − KH (6×6) + one row per third party k: id,
                             i's and j's pair versions with k, flags, σ_ik, σ_jk
                             (k sets [σ_ki σ_kj] ← [σ_kiσ_ikᵀ σ_kjσ_jkᵀ] Tᵀ)
                                                                             310 B + 155 B·n
  FactorReply        i → j   a JointReply + the ids of i's partners j had no factor for
                                                                             93 B + 2 B·n
Baselines, encoded the same way:
  StateBroadcast     i → all x_i, Σ_ii (full 3×3) — continuous broadcast     12 scalars
  OdometryUpload     i → centre (v, ω) — CCL streaming                        2 scalars
  DetectionUpload    i → centre target kind/id, ρ, φ, R (triangle) — CCL      5 scalars
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from dcl_hil.estimator.errors import MessageFormatError

VERSION = 1
HEADER = struct.Struct("<BBHHIq")
BROADCAST = 0xFFFF
CENTRE = 0xFFFE

# flags
FACTOR_VALID = 0x01  # BeliefSnapshot: σ_ji is trustworthy (no lost reply since the last exchange)
APPLIED = 0x02  # JointReply: the update was applied (otherwise gated/refused: keep your belief)
NOTIFIED = 0x04  # JointReply: third parties were notified: reset your factors to I (exact mode)
ROW_INVALID = 0x01  # row flags: this pair's cross-covariance is not trustworthy (fall back to CI)


# |t| below this is carried exactly as int64 nanoseconds (±292 years around the epoch)
T_LIMIT_S = 9.2e9
# node ids a message can address: 0xFFFE and 0xFFFF are the centre and broadcast
NODE_IDS = range(CENTRE)
TARGET_IDS = range(0x10000)  # DetectionUpload.target (u16): a robot or landmark id


def to_ns(t: float) -> int:
    """Seconds → integer nanoseconds (rounded), refusing what the int64 header cannot hold."""
    if not abs(t) < T_LIMIT_S:  # also NaN
        raise MessageFormatError(f"time {t!r} s: messages carry |t| < {T_LIMIT_S:g} s as int64 ns")
    return round(t * 1e9)


def is_node_id(robot: object) -> bool:
    """Whether `robot` fits a message's src/dst field (an int in NODE_IDS)."""
    return isinstance(robot, int | np.integer) and not isinstance(robot, bool) and robot in NODE_IDS


def from_ns(t_ns: int) -> float:
    """Seconds, correctly rounded (a division, not `* 1e-9`: exact wherever t is representable)."""
    return t_ns / 1e9


def tri(P: np.ndarray) -> tuple[float, ...]:
    """Upper triangle of a symmetric 3×3, row major: P00 P01 P02 P11 P12 P22."""
    (a, b, c), (_, d, e), (_, _, f) = np.asarray(P, dtype=float).tolist()
    return (a, b, c, d, e, f)


def untri(values) -> np.ndarray:
    a, b, c, d, e, f = values
    return np.array([[a, b, c], [b, d, e], [c, e, f]], dtype=float)


@dataclass(frozen=True, slots=True)
class _Message:
    TYPE: ClassVar[int] = 0
    BODY: ClassVar[struct.Struct] = struct.Struct("<")

    src: int
    dst: int
    seq: int
    t_ns: int

    @property
    def t(self) -> float:
        return from_ns(self.t_ns)

    def _body(self) -> tuple:
        return ()

    @classmethod
    def _from_body(cls, head: dict, body: tuple):
        return cls(**head)

    def to_bytes(self) -> bytes:
        head = HEADER.pack(VERSION, self.TYPE, self.src, self.dst, self.seq, self.t_ns)
        return head + self.BODY.pack(*self._body())

    @classmethod
    def size(cls) -> int:
        return HEADER.size + cls.BODY.size

    @classmethod
    def from_bytes(cls, data: bytes):
        if len(data) != cls.size():
            raise MessageFormatError(
                f"{cls.__name__}: {len(data)} bytes, expected {cls.size()} (header+body)"
            )
        return cls._from_body(cls._head(data), cls.BODY.unpack_from(data, HEADER.size))

    @classmethod
    def _head(cls, data: bytes) -> dict:
        version, mtype, src, dst, seq, t_ns = HEADER.unpack_from(data)
        if version != VERSION:
            raise MessageFormatError(f"{cls.__name__}: version {version}, expected {VERSION}")
        if mtype != cls.TYPE:
            raise MessageFormatError(f"{cls.__name__}: type byte {mtype}, expected {cls.TYPE}")
        return {"src": src, "dst": dst, "seq": seq, "t_ns": t_ns}


class _Rows:
    """Mixin: a fixed body whose last field is the row count n, then n `ROW`-typed rows."""

    ROW: ClassVar[np.dtype]

    def to_bytes(self) -> bytes:
        return _Message.to_bytes(self) + np.ascontiguousarray(self.rows, self.ROW).tobytes()

    @classmethod
    def from_bytes(cls, data: bytes):
        fixed = cls.size()
        if len(data) < fixed:
            raise MessageFormatError(f"{cls.__name__}: {len(data)} bytes, shorter than {fixed}")
        head, body = cls._head(data), cls.BODY.unpack_from(data, HEADER.size)
        n = body[-1]
        if len(data) != fixed + n * cls.ROW.itemsize:
            raise MessageFormatError(
                f"{cls.__name__}: {len(data)} bytes, expected {fixed} + {n} rows of "
                f"{cls.ROW.itemsize}"
            )
        rows = np.frombuffer(data, cls.ROW, count=n, offset=fixed)
        return cls._from_body(head, body[:-1], rows)


@dataclass(frozen=True, slots=True)
class ObservationNotice(_Message):
    TYPE: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class BeliefSnapshot(_Message):
    TYPE: ClassVar[int] = 2
    BODY: ClassVar[struct.Struct] = struct.Struct("<B18d")

    x: tuple[float, ...] = (0.0,) * 3
    P: tuple[float, ...] = (0.0,) * 6
    sigma: tuple[float, ...] = (0.0,) * 9
    flags: int = FACTOR_VALID

    def _body(self) -> tuple:
        return (self.flags, *self.x, *self.P, *self.sigma)

    @classmethod
    def _from_body(cls, head, body):
        return cls(**head, **BeliefSnapshot._fields(body))

    @staticmethod
    def _fields(body: tuple) -> dict:
        return {"flags": body[0], "x": body[1:4], "P": body[4:10], "sigma": body[10:19]}


@dataclass(frozen=True, slots=True)
class JointReply(_Message):
    TYPE: ClassVar[int] = 3
    BODY: ClassVar[struct.Struct] = struct.Struct("<B9d")

    x: tuple[float, ...] = (0.0,) * 3
    P: tuple[float, ...] = (0.0,) * 6
    flags: int = APPLIED

    def _body(self) -> tuple:
        return (self.flags, *self.x, *self.P)

    @classmethod
    def _from_body(cls, head, body):
        return cls(**head, flags=body[0], x=body[1:4], P=body[4:10])


SNAPSHOT_ROW = np.dtype([("id", "<u2"), ("ver", "<u4"), ("flags", "u1"), ("sigma", "<f8", (3, 3))])
UPDATE_ROW = np.dtype(
    [("id", "<u2"), ("ver_i", "<u4"), ("ver_j", "<u4"), ("flags", "u1"),
     ("s_i", "<f8", (3, 3)), ("s_j", "<f8", (3, 3))]
)  # fmt: skip
ID_ROW = np.dtype([("id", "<u2")])


@dataclass(frozen=True, slots=True, eq=False)
class FactorSnapshot(_Rows, BeliefSnapshot):
    """A BeliefSnapshot with j's pair version `version` (third-party updates of the pair i–j
    since its last exchange) and j's other factors as rows (exact third-party bookkeeping)."""

    TYPE: ClassVar[int] = 7
    BODY: ClassVar[struct.Struct] = struct.Struct("<B18dIH")
    ROW: ClassVar[np.dtype] = SNAPSHOT_ROW

    version: int = 0
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, SNAPSHOT_ROW))

    def _body(self) -> tuple:
        return (*BeliefSnapshot._body(self), self.version, len(self.rows))

    @classmethod
    def _from_body(cls, head, body, rows):
        return cls(**head, **BeliefSnapshot._fields(body), version=body[19], rows=rows)


@dataclass(frozen=True, slots=True, eq=False)
class ThirdPartyUpdate(_Rows, _Message):
    """Observer i's Schmidt rows after its joint update with `partner` j, broadcast to all: the
    pair's T = I − KH and one row per third party k (σ_ik, σ_jk, pair versions, flags)."""

    TYPE: ClassVar[int] = 8
    BODY: ClassVar[struct.Struct] = struct.Struct("<H36dH")
    ROW: ClassVar[np.dtype] = UPDATE_ROW

    partner: int = 0
    gains: tuple[float, ...] = (0.0,) * 36  # T = I − KH, 6×6 row major
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, UPDATE_ROW))

    def _body(self) -> tuple:
        return (self.partner, *self.gains, len(self.rows))

    @classmethod
    def _from_body(cls, head, body, rows):
        return cls(**head, partner=body[0], gains=body[1:], rows=rows)


@dataclass(frozen=True, slots=True, eq=False)
class FactorReply(_Rows, JointReply):
    """A JointReply (NOTIFIED) with the ids of the observer's partners j had no factor for."""

    TYPE: ClassVar[int] = 9
    BODY: ClassVar[struct.Struct] = struct.Struct("<B9dH")
    ROW: ClassVar[np.dtype] = ID_ROW

    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, ID_ROW))

    def _body(self) -> tuple:
        return (*JointReply._body(self), len(self.rows))

    @classmethod
    def _from_body(cls, head, body, rows):
        return cls(**head, flags=body[0], x=body[1:4], P=body[4:10], rows=rows)


@dataclass(frozen=True, slots=True)
class StateBroadcast(_Message):
    TYPE: ClassVar[int] = 4
    BODY: ClassVar[struct.Struct] = struct.Struct("<12d")

    x: tuple[float, ...] = (0.0,) * 3
    P: tuple[float, ...] = (0.0,) * 9

    def _body(self) -> tuple:
        return (*self.x, *self.P)

    @classmethod
    def _from_body(cls, head, body):
        return cls(**head, x=body[:3], P=body[3:])


@dataclass(frozen=True, slots=True)
class OdometryUpload(_Message):
    TYPE: ClassVar[int] = 5
    BODY: ClassVar[struct.Struct] = struct.Struct("<2d")

    v: float = 0.0
    w: float = 0.0

    def _body(self) -> tuple:
        return (self.v, self.w)

    @classmethod
    def _from_body(cls, head, body):
        return cls(**head, v=body[0], w=body[1])


@dataclass(frozen=True, slots=True)
class DetectionUpload(_Message):
    TYPE: ClassVar[int] = 6
    BODY: ClassVar[struct.Struct] = struct.Struct("<BH5d")
    LANDMARK: ClassVar[int] = 0
    ROBOT: ClassVar[int] = 1

    kind: int = 0
    target: int = 0
    range: float = 0.0
    bearing: float = 0.0
    R: tuple[float, ...] = (0.0,) * 3

    @classmethod
    def from_event(cls, ev, seq: int, dst: int = CENTRE) -> DetectionUpload:
        """From a LandmarkObservation or RobotObservation (duck-typed on `landmark`)."""
        landmark = getattr(ev, "landmark", None)
        src = ev.robot if landmark is not None else ev.observer
        kind, target = (
            (cls.LANDMARK, landmark) if landmark is not None else (cls.ROBOT, ev.observed)
        )
        R = np.asarray(ev.R, dtype=float)
        return cls(
            src=src, dst=dst, seq=seq & 0xFFFFFFFF, t_ns=to_ns(ev.t), kind=kind,
            target=target, range=ev.range, bearing=ev.bearing,
            R=(float(R[0, 0]), float(R[0, 1]), float(R[1, 1])),
        )  # fmt: skip

    def _body(self) -> tuple:
        return (self.kind, self.target, self.range, self.bearing, *self.R)

    @classmethod
    def _from_body(cls, head, body):
        return cls(**head, kind=body[0], target=body[1], range=body[2], bearing=body[3], R=body[4:])


MESSAGE_TYPES = {
    m.TYPE: m
    for m in (
        ObservationNotice,
        BeliefSnapshot,
        JointReply,
        StateBroadcast,
        OdometryUpload,
        DetectionUpload,
        FactorSnapshot,
        ThirdPartyUpdate,
        FactorReply,
    )
}


def decode(data: bytes) -> _Message:
    """Decode any message by its type byte."""
    if len(data) < HEADER.size:
        raise MessageFormatError(f"{len(data)} bytes: shorter than the {HEADER.size}-byte header")
    if data[0] != VERSION:
        raise MessageFormatError(f"version {data[0]}, expected {VERSION}")
    cls = MESSAGE_TYPES.get(data[1])
    if cls is None:
        raise MessageFormatError(f"unknown type byte {data[1]}; known {sorted(MESSAGE_TYPES)}")
    return cls.from_bytes(data)
