"""Broken devices for the conformance mutation tests: mock subclasses that each break one rule.

Each rewrites only what crosses the wire (the bytes a device hands its UART, the bytes it hears,
the frames it queues), using the public codecs, so they stay valid whatever the mocks' internals.
"""

from __future__ import annotations

import re
import struct

from dcl_hil.drivers.encoder import md49_protocol as mp
from dcl_hil.drivers.rplidar.protocol import (
    AnswerType,
    Command,
    encode_descriptor,
    encode_motor_pwm,
    encode_request,
    encode_stream_descriptor,
)
from firmware_mocks.can_encoder_node import CanEncoderNode
from firmware_mocks.md49 import MD49Board
from firmware_mocks.rplidar_a2 import RplidarA2


# -- broken RPLIDARs ------------------------------------------------------------------------
class Rewriting(RplidarA2):
    """Rewrite each chunk the device hands its UART (`rewrite`), or the host's bytes (`hear`)."""

    def rewrite(self, chunk: bytes) -> bytes:
        return chunk

    def hear(self, data: bytes) -> bytes:
        return data

    def transmit(self, t):
        return [(tr, out) for tr, chunk in super().transmit(t) if (out := self.rewrite(chunk))]

    def receive(self, data, t):
        super().receive(self.hear(data), t)


class SampleRateTooLong(Rewriting):
    """GET_SAMPLERATE framed as 5 bytes (a wrong reply length)."""

    def rewrite(self, chunk):
        head = encode_descriptor(4, 0, AnswerType.SAMPLE_RATE)
        return (
            encode_descriptor(5, 0, 0x15) + chunk[7:] + b"\0" if chunk.startswith(head) else chunk
        )


class StandardWithCapsuleDescriptor(Rewriting):
    """SCAN answered with the Express descriptor type (a wrong descriptor)."""

    def rewrite(self, chunk):
        if chunk == encode_stream_descriptor(AnswerType.MEASUREMENT):
            return encode_descriptor(5, 1, AnswerType.CAPSULED)
        return chunk


class BadCapsuleChecksum(Rewriting):
    """The second ultra capsule of every stream carries a wrong checksum nibble."""

    capsules = 0

    def rewrite(self, chunk):
        if chunk == encode_stream_descriptor(AnswerType.ULTRA_CAPSULED):
            self.capsules = 0
        elif len(chunk) == 132:
            self.capsules += 1
            if self.capsules == 2:
                return bytes([chunk[0] ^ 0x01]) + chunk[1:]
        return chunk


class LyingSampleRate(Rewriting):
    """GET_LIDAR_CONF says 100 µs per sample for Sensitivity (id 3); it samples every 127 µs."""

    def rewrite(self, chunk):
        head = encode_descriptor(8, 0, AnswerType.LIDAR_CONF) + b"\x71\0\0\0"
        last = self.requests_seen[-1].payload if self.requests_seen else b""
        if chunk.startswith(head) and last[4:6] == b"\x03\0":
            return head + struct.pack("<I", 100 * 256)
        return chunk


class NoBanner(Rewriting):
    def rewrite(self, chunk):
        return b"" if chunk.startswith(b"RP LIDAR") else chunk


class IgnoresStop(Rewriting):
    def hear(self, data):
        return data.replace(encode_request(Command.STOP), b"")


class IgnoresPwm(Rewriting):
    """The accessory board holds PWM 660 whatever it is sent."""

    def hear(self, data):
        return re.sub(rb"\xa5\xf0\x02..(.)", lambda m: encode_motor_pwm(660), data, flags=re.S)


# -- broken MD49 boards ---------------------------------------------------------------------
class ShortVi(MD49Board):
    """GET VI answers 2 of its 3 bytes (a truncated reply)."""

    def receive(self, data, t):
        self.vi_asked = self.vi_asked or bytes([0, mp.Command.GET_VI]) in data
        super().receive(data, t)

    vi_asked = False

    def transmit(self, t):
        out = []
        for tr, chunk in super().transmit(t):
            if self.vi_asked and len(chunk) == 3:
                chunk, self.vi_asked = chunk[:2], False
            out.append((tr, chunk))
        return out


# -- broken CAN nodes -----------------------------------------------------------------------
class RewritingTicks(CanEncoderNode):
    """Rewrite each WHEEL_TICKS frame the node queues (`rewrite(msg)`, in place)."""

    def rewrite(self, msg) -> None:
        pass

    def transmit(self, t):
        frames = super().transmit(t)
        for msg in frames:
            if msg.arbitration_id == 0x120:
                self.rewrite(msg)
        return frames


class SkippingSeq(RewritingTicks):
    """WHEEL_TICKS seq advances by 2."""

    def rewrite(self, msg):
        msg.data[6] = (2 * msg.data[6]) % 256


class ExtendedIds(RewritingTicks):
    def rewrite(self, msg):
        msg.is_extended_id = True
