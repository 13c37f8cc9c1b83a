"""Values and events of the RPLIDAR codec: frozen dataclasses, checked where they are built.

Readings (`DeviceInfo`, `Health`, `SampleRate`, `ConfReply`, `ScanMode`, `HQNode`) and the events
the decoders return (`Request`, `Descriptor`, `Response`); measurement batches are
`Nodes` (`_nodes.py`), which decode on demand.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from dcl_hil.drivers.rplidar._constants import HEALTH_STATUS
from dcl_hil.drivers.rplidar.errors import LocalProtocolError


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


@dataclass(frozen=True, slots=True)
class HQNode:
    """One node in the Slamtec HQ convention (§5.5)."""

    sync_flag: int
    quality: int
    angle_z_q14: int
    dist_mm_q2: int
