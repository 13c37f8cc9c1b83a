"""The bench playing the host on an MD49 board until a real host takes over.

So that a robot follows the scenario's velocity profile even when no node drives it (an external
lidar client should see motion), the bench writes MD49 SET SPEED 1 / SET SPEED 2 frames computed
from the profile into the board, 20 times a second. The motion therefore goes through the board's
own control path: its speed quantization, acceleration ramp and serial timeout.

The autopilot uses the board's power-on settings (mode 0: 128 = stop; motor 1 = left, motor 2 =
right) and never changes mode, acceleration or timeout, so a host that takes over finds the board as
it would after power-up, apart from the speeds. The first complete host frame that sets a speed or
changes what a speed byte means (SET MODE, ENABLE/DISABLE REGULATOR) hands control to the host for
good: after a SET MODE 1 a mode-0 byte such as 140 (slow forward) reads as −116 (almost full
reverse), so an autopilot that waited for the host's first speed would drive the robot backwards
in between. Autopilot frames are injected only while the host's byte stream is between frames, so
they can never split one of the host's commands.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from dcl_hil.drivers.encoder import md49_protocol as md49
from dcl_hil.drivers.encoder.md49_protocol import CommandParser
from dcl_hil.emulator.devices import MotorBoard

SET_SPEED = (md49.Command.SET_SPEED_1, md49.Command.SET_SPEED_2_TURN)
# host commands after which the autopilot's frames would override the host or mean something else
TAKE_OVER = frozenset(
    (
        *SET_SPEED,
        md49.Command.SET_MODE,
        md49.Command.ENABLE_REGULATOR,
        md49.Command.DISABLE_REGULATOR,
    )
)
STOP_MODE0 = md49.stop_byte(0)
PERIOD = 0.05  # s between autopilot commands


def mode0_speed_byte(wheel_rad_s: float) -> int:
    """Mode-0 speed byte commanding an output-shaft speed (the host's `speed_units` scale)."""
    return md49.speed_byte(STOP_MODE0 + md49.speed_units(wheel_rad_s), 0)


def set_speed_frames(left_rad_s: float, right_rad_s: float) -> bytes:
    """SET SPEED 1 (left motor) and SET SPEED 2 (right motor) frames, mode 0."""
    return md49.encode(SET_SPEED[0], mode0_speed_byte(left_rad_s)) + md49.encode(
        SET_SPEED[1], mode0_speed_byte(right_rad_s)
    )


def _always() -> float:
    return -math.inf


class Autopilot:
    """A `SerialDevice` wrapper around an MD49 mock that drives it from a velocity profile.

    `command(t) -> (v, ω)` is the body velocity wanted at t; `radius`/`track` the nominal wheel
    radius and track the host would use to turn it into wheel speeds.
    """

    def __init__(
        self,
        md49: MotorBoard,
        command: Callable[[float], tuple[float, float]],
        radius: float,
        track: float,
    ) -> None:
        self.md49, self.command, self.radius, self.track = md49, command, radius, track
        self._host = CommandParser()  # where the host's byte stream is in the framing
        self._host_frames = 0  # host frames that take over (TAKE_OVER)
        self.next_drive = 0.0  # no frame before this time (inf once a host has taken over)
        # the board's `next_ready()` (when its queued answer is ready), or now-always (-inf) for
        # boards that do not tell; bound once, as the bench asks every physics step
        self.next_ready: Callable[[], float] = getattr(md49, "next_ready", _always)
        self.frames_sent = 0

    @property
    def host_in_control(self) -> bool:
        return self._host_frames > 0

    @property
    def baudrate(self) -> int:
        return self.md49.baudrate

    @property
    def present(self) -> bool:
        """False while the board is unplugged (a fault), so its endpoint vanishes."""
        return getattr(self.md49, "present", True)

    def receive(self, data: bytes, t: float) -> None:
        for event in self._host.feed(data):
            if event.command in TAKE_OVER:
                self._host_frames += 1
        self.md49.receive(data, t)

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        return self.md49.transmit(t)

    def set_dtr(self, level: bool, t: float) -> None:
        self.md49.set_dtr(level, t)

    def drive(self, t: float) -> None:
        """Send the profile's speeds if one autopilot period has passed and the host lets us."""
        if t < self.next_drive or self._host.buffered:  # the host is inside a frame
            return
        if self.host_in_control:
            self.next_drive = math.inf
            return
        self.next_drive = t + PERIOD
        v, w = self.command(t)
        half = 0.5 * w * self.track
        self.md49.receive(set_speed_frames((v - half) / self.radius, (v + half) / self.radius), t)
        self.frames_sent += 2
