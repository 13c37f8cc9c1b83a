"""Small stand-ins for the firmware mocks, for bench plumbing tests that must not depend on them.

`FakeMD49` understands only mode-0 SET SPEED 1/2 and GET ENCODERS (0x25, `>ii` replies, counts by
floor as the board does); `FakeLidar` streams 4-byte samples (`<HH`: clockwise angle in 1/64°,
distance in 1/4 mm) at a fixed sample rate from its `RangeSource`.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from dcl_hil.drivers.encoder.md49_protocol import RAD_S_PER_UNIT
from dcl_hil.emulator.autopilot import STOP_MODE0
from dcl_hil.emulator.devices import DeviceContext, RobotDevices


class FakeMD49:
    baudrate = 38400

    def __init__(self, source, counts_per_rev: int = 980) -> None:
        self.source, self.cpr = source, counts_per_rev
        self.speed = [STOP_MODE0, STOP_MODE0]
        self._buf = bytearray()
        self._out: list[tuple[float, bytes]] = []
        self.received = bytearray()

    def receive(self, data: bytes, t: float) -> None:
        self.received += data
        self._buf += data
        while len(self._buf) >= 2:
            if self._buf[0] != 0:
                del self._buf[0]
                continue
            cmd = self._buf[1]
            if cmd in (0x31, 0x32):
                if len(self._buf) < 3:
                    return
                self.speed[cmd - 0x31] = self._buf[2]
                del self._buf[:3]
            elif cmd == 0x25:
                left, right = self.source.wheel_angles(t)
                counts = [math.floor(a * self.cpr / (2 * math.pi)) for a in (left, right)]
                self._out.append((t, struct.pack(">ii", *counts)))
                del self._buf[:2]
            else:
                del self._buf[:2]

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        out, self._out = self._out, []
        return out

    def set_dtr(self, level: bool, t: float) -> None:
        pass

    def wheel_speed_targets(self, t: float) -> tuple[float, float]:
        return tuple((s - STOP_MODE0) * RAD_S_PER_UNIT for s in self.speed)


class FakeLidar:
    baudrate = 115200
    rate = 1968.5  # samples/s (standard-scan rate of an A2)
    scan_hz = 10.0

    def __init__(self, source) -> None:
        self.source = source
        self.sent = 0

    def receive(self, data: bytes, t: float) -> None:
        pass

    def set_dtr(self, level: bool, t: float) -> None:
        pass

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        n = int(t * self.rate) + 1 - self.sent
        if n <= 0:
            return []
        idx = np.arange(self.sent, self.sent + n)
        self.sent += n
        times = idx / self.rate
        angle = (2 * math.pi * self.scan_hz * times) % (2 * math.pi)
        dist, _ = self.source.ranges(times, angle)
        payload = np.empty((n, 2), "<u2")
        payload[:, 0] = np.rint(np.degrees(angle) * 64) % (360 * 64)
        payload[:, 1] = np.rint(np.minimum(dist, 16.0) * 4000)
        return [(float(times[-1]), payload.tobytes())]


def decode_fake_lidar(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(clockwise angle [rad], distance [m]) of FakeLidar samples."""
    a = np.frombuffer(data[: len(data) // 4 * 4], "<u2").reshape(-1, 2)
    return np.radians(a[:, 0] / 64.0), a[:, 1] / 4000.0


def fake_devices(ctx: DeviceContext) -> RobotDevices:
    lidar = FakeLidar(ctx.lidar_source) if ctx.lidar_source is not None else None
    return RobotDevices(
        md49=FakeMD49(ctx.wheel_source, ctx.robot.encoders.counts_per_rev), lidar=lidar
    )
