"""The autopilot follows the host's MD49 framing with the protocol's own parser, as it did."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from dcl_hil.drivers.encoder import md49_protocol as md49
from dcl_hil.emulator.autopilot import SET_SPEED, Autopilot


class ReferenceFraming:
    """The autopilot's former private copy of the framing (sync, command, optional data byte)."""

    def __init__(self) -> None:
        self.state = "sync"
        self.cmd = 0
        self.speed_frames = 0

    def feed(self, data: bytes) -> None:
        for b in data:
            if self.state == "sync":
                self.state = "cmd" if b == md49.SYNC else "sync"
            elif self.state == "cmd":
                if b == md49.SYNC:
                    continue
                self.cmd = b
                self.state = "data" if b in md49.WITH_DATA else "sync"
            else:
                if self.cmd in SET_SPEED:
                    self.speed_frames += 1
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


host_bytes = st.sampled_from([0x00, 0x00, 0x31, 0x32, 0x33, 0x34, 0x21, 0x25, 0x35, 0xAD, 0x80])
chunks = st.lists(st.binary(max_size=0) | st.lists(host_bytes, max_size=7).map(bytes), max_size=30)


@settings(max_examples=150, deadline=None)
@given(chunks)
def test_autopilot_injects_only_between_host_frames_until_a_host_speed_frame(stream):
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
        assert injected == (reference.state == "sync" and reference.speed_frames == 0)
        assert pilot.host_in_control == (reference.speed_frames > 0)
        if injected:  # two whole frames, which the board's parser reads as two commands
            assert len(board.received) - before == 6
