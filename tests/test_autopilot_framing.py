"""The autopilot follows the host's MD49 framing with the protocol's own parser, as it did, and
hands over on the host's first frame that sets a speed or changes what a speed byte means."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from dcl_hil.drivers.encoder import md49_protocol as md49
from dcl_hil.emulator.autopilot import TAKE_OVER, Autopilot
from firmware_mocks.md49 import MD49Board


class ReferenceFraming:
    """The autopilot's former private copy of the framing (sync, command, optional data byte),
    counting the frames that take over (SET SPEED, SET MODE, regulator on/off)."""

    def __init__(self) -> None:
        self.state = "sync"
        self.cmd = 0
        self.takeover_frames = 0

    def feed(self, data: bytes) -> None:
        for b in data:
            if self.state == "sync":
                self.state = "cmd" if b == md49.SYNC else "sync"
            elif self.state == "cmd":
                if b == md49.SYNC:
                    continue
                self.cmd = b
                self.state = "data" if b in md49.WITH_DATA else "sync"
                self.takeover_frames += b in (0x36, 0x37)  # regulator off / on: no data byte
            else:
                if self.cmd in (0x31, 0x32, 0x34):
                    self.takeover_frames += 1
                self.state = "sync"


class RecordingBoard:
    baudrate = 38400

    def __init__(self) -> None:
        self.received = bytearray()

    def receive(self, data: bytes, t: float) -> None:
        self.received += data

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        return []

    def set_dtr(self, level: bool, t: float) -> None:
        pass


host_bytes = st.sampled_from(
    [0x00, 0x00, 0x31, 0x32, 0x33, 0x34, 0x36, 0x21, 0x25, 0x35, 0x39, 0xAD, 0x80]
)
chunks = st.lists(st.binary(max_size=0) | st.lists(host_bytes, max_size=7).map(bytes), max_size=30)


@settings(max_examples=150, deadline=None)
@given(chunks)
def test_autopilot_injects_only_between_host_frames_until_a_host_takes_over(stream):
    board = RecordingBoard()
    pilot = Autopilot(board, lambda t: (0.2, 0.1), radius=0.06, track=0.3)
    reference = ReferenceFraming()
    for k, chunk in enumerate(stream):
        pilot.receive(chunk, float(k))
        reference.feed(chunk)
        sent = pilot.frames_sent
        before = len(board.received)
        pilot.drive(float(k) + 0.5)
        injected = pilot.frames_sent > sent
        assert injected == (reference.state == "sync" and reference.takeover_frames == 0)
        assert pilot.host_in_control == (reference.takeover_frames > 0)
        if injected:  # two whole frames, which the board's parser reads as two commands
            assert len(board.received) - before == 6


def test_a_host_mode_change_hands_over_before_its_first_speed() -> None:
    """A host's SET MODE 1 ends the autopilot: its mode-0 frames would read as signed speeds
    (0x8C, slow forward in mode 0, is −116 in mode 1) and drive the robot backwards until the
    host's first SET SPEED."""
    board = MD49Board()
    pilot = Autopilot(board, lambda t: (0.2, 0.0), radius=0.06, track=0.3)
    pilot.drive(0.0)
    assert board.speed1 > 128 and board.speed2 > 128  # forward in mode 0
    pilot.receive(md49.encode(md49.Command.SET_MODE, 1), 0.01)
    assert pilot.host_in_control
    for k in range(1, 5):
        pilot.drive(k * 0.05)
    assert pilot.frames_sent == 2  # nothing after the mode change
    assert board.mode == 1 and (board.speed1, board.speed2) == (0, 0)  # stopped, not reversing
    assert set(TAKE_OVER) >= {md49.Command.SET_SPEED_1, md49.Command.SET_MODE}
