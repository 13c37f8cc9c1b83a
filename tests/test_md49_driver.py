"""The MD49 host driver against the board mock in lockstep: polls, stale input, misses, recovery."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dcl_hil.drivers.encoder import md49_protocol as p
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY
from dcl_hil.drivers.encoder.errors import EncoderTimeout
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.transport import byte_time
from firmware_mocks.md49 import MD49Board
from tests.md49_harness import StaticWheels, lockstep

COUNT = 2 * math.pi / 980


def driver_for(board, **kwargs):
    host_baud = kwargs.pop("host_baud", 38400)
    clock, port = lockstep(board, host_baud=host_baud)
    md49 = MD49(port, clock=lambda: clock.now, sleep=clock.advance, backoff=0.01, **kwargs)
    return clock, port, md49


def test_read_encoders_decodes_and_timestamps_the_latch_and_the_last_byte():
    board = MD49Board(StaticWheels(980.5 * COUNT, -979.5 * COUNT))
    clock, _port, md49 = driver_for(board)
    t0 = clock.now
    ticks = md49.read_encoders()
    assert (ticks.left, ticks.right, ticks.counter_bits) == (980, -980, 32)
    assert ticks.device_time == pytest.approx(t0 + 2 * byte_time(38400))
    assert ticks.stamp == pytest.approx(t0 + 10 * byte_time(38400) + board.turnaround, abs=1e-6)
    assert ticks.flags & DISCONTINUITY  # the first sample is a baseline
    assert not md49.read_encoders().flags & DISCONTINUITY


def test_stale_input_is_flushed_before_each_request_and_counted():
    board = MD49Board(StaticWheels(5.5 * COUNT, 6.5 * COUNT))
    clock, port, md49 = driver_for(board)
    port.rx.send(b"\xde\xad\xbe", clock.now)  # late bytes of an earlier exchange
    clock.advance(0.01)
    ticks = md49.read_encoders()
    assert (ticks.left, ticks.right) == (5, 6)
    assert md49.reader.rejected_bytes == 3


class MuteFirst(MD49Board):
    """A board that does not answer its next `mute` GET requests (a noisy line)."""

    def __init__(self, mute: int, **kwargs) -> None:
        super().__init__(**kwargs)
        self.mute = mute

    def _apply(self, command, data) -> None:
        if self.mute > 0 and command in p.REPLY_LENGTH:
            self.mute -= 1
            return
        super()._apply(command, data)


def test_a_missed_reply_is_retried_and_counted():
    _clock, _port, md49 = driver_for(MuteFirst(1, wheels=StaticWheels(10.5 * COUNT, 0.0)))
    assert md49.read_encoders().left == 10
    assert (md49.reader.misses, md49.reader.replies) == (1, 1)


def test_a_dead_board_raises_a_typed_error_naming_the_port_and_what_to_check():
    _clock, _port, md49 = driver_for(MuteFirst(10**6), retries=1, reopen_attempts=1)
    with pytest.raises(EncoderTimeout, match=r"md49-wire at 38400 baud.*24 V supply"):
        md49.read_encoders()
    assert md49.reader.misses == 4  # (retries + 1) × (reopen_attempts + 1)


def test_recovery_after_reopen_rebaselines():
    board = MuteFirst(0, wheels=StaticWheels(10.5 * COUNT, 0.0))
    _clock, _port, md49 = driver_for(board, retries=2)
    md49.read_encoders()  # baseline is consumed by the first sample
    board.mute = 3
    ticks = md49.read_encoders()
    assert md49.reconnects == 1
    assert ticks.flags & DISCONTINUITY


def test_a_short_reply_is_never_decoded():
    class Truncating(MD49Board):
        def transmit(self, t):
            return [(tr, chunk[:5]) for tr, chunk in super().transmit(t)]

    _clock, _port, md49 = driver_for(Truncating(), retries=0, reopen_attempts=0)
    with pytest.raises(EncoderTimeout):
        md49.read_encoders()
    assert md49.reader.rejected_bytes == 5


def test_wrong_baud_yields_a_timeout_not_a_wrong_count():
    board = MD49Board(StaticWheels(980.5 * COUNT, 0.0), baudrate=9600)
    _clock, _port, md49 = driver_for(board, retries=0, reopen_attempts=0)
    with pytest.raises(EncoderTimeout):
        md49.read_encoders()


def test_speed_mode_and_config_commands_reach_the_board():
    board = MD49Board()
    clock, _port, md49 = driver_for(board)
    md49.set_mode(1)
    md49.set_acceleration(10)
    md49.set_timeout(False)
    md49.set_regulator(False)
    md49.set_speeds(-128, 0)  # 0x00 data byte: stop in mode 1
    clock.advance(0.01)
    assert (board.mode, board.accel, board.timeout_enabled, board.regulator) == (
        1,
        10,
        False,
        False,
    )
    assert (board.speed1, board.speed2) == (0x80, 0x00)
    assert md49.speeds() == (-128, 0)
    assert md49.volts() == 24
    assert md49.version() == 1
    assert md49.error() == 0
    assert md49.currents() == (0.0, 0.0)


def test_reset_encoders_rebaselines_the_next_sample():
    board = MD49Board(StaticWheels(100.5 * COUNT, 100.5 * COUNT))
    _clock, _port, md49 = driver_for(board)
    md49.read_encoders()
    md49.reset_encoders()
    ticks = md49.read_encoders()
    assert (ticks.left, ticks.right) == (0, 0)
    assert ticks.flags & DISCONTINUITY


def test_lockstep_poll_and_collect_never_advance_the_clock():
    board = MD49Board(StaticWheels(7.5 * COUNT, 8.5 * COUNT))
    clock, _port, md49 = driver_for(board)
    md49.start_read_encoders()
    t_start = clock.now
    assert md49.collect() is None
    assert clock.now == t_start
    samples = []
    while not samples:
        clock.advance(1e-3)
        ticks = md49.collect()
        if ticks is not None:
            samples.append(ticks)
    assert (samples[0].left, samples[0].right) == (7, 8)
    assert not md49.pending


def test_lockstep_collect_gives_up_after_the_timeout():
    clock, _port, md49 = driver_for(MuteFirst(1), timeout=0.05)
    md49.start_read_encoders()
    clock.advance(0.06)
    assert md49.collect() is None
    assert (md49.reader.misses, md49.pending) == (1, False)


def test_samples_are_paced_at_the_configured_rate():
    _clock, _port, md49 = driver_for(MD49Board(), rate_hz=6.0)
    stamps = [s.stamp for s in md49.samples(4)]
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert gaps == pytest.approx([1 / 6] * 3, abs=2e-4)


class RandomBoard:
    """A 'device' answering each request with arbitrary bytes."""

    baudrate = 38400

    def __init__(self, replies: list[bytes]) -> None:
        self.replies = list(replies)
        self.out: list[tuple[float, bytes]] = []
        self.sent = 0

    def receive(self, data: bytes, t: float) -> None:
        if self.replies:
            chunk = self.replies.pop(0)
            self.sent += len(chunk)
            self.out.append((t, chunk))

    def transmit(self, t: float):
        ready, self.out = self.out, []
        return ready

    def set_dtr(self, level: bool, t: float) -> None:
        pass


@settings(max_examples=40, deadline=None)
@given(st.lists(st.binary(max_size=20), min_size=1, max_size=8))
def test_random_replies_never_escape_the_driver_loop_and_every_byte_is_accounted(replies):
    board = RandomBoard(replies)
    clock, port, md49 = driver_for(board, retries=0, reopen_attempts=0)
    decoded = 0
    for _ in range(len(replies)):
        try:
            md49.read_encoders()
            decoded += 8
        except EncoderTimeout:
            pass
    clock.advance(0.1)
    md49.reader.discard(port.in_waiting)
    assert decoded + md49.reader.rejected_bytes == board.sent


def test_a_nan_velocity_command_stops_the_motors_and_is_counted():
    from dcl_hil.drivers.encoder.emg49 import Emg49Geometry
    from dcl_hil.node import RobotNode

    board = MD49Board(StaticWheels())
    clock, _port, md49 = driver_for(board)
    wanted = iter([(0.3, 0.0), (math.nan, 0.0), (0.2, math.inf)])
    node = RobotNode(1, Emg49Geometry(track_width=0.34), md49=md49, command=lambda t: next(wanted))
    node.start(clock.now)
    speeds = []
    for _ in range(3):
        node.step(clock.now)
        clock.advance(node.command_period)
        speeds.append((board.speed1, board.speed2))
    assert speeds[0] == (48, 48)  # 0.3 m/s on a 62.5 mm radius: 4.8 rad/s, 0.1006 rad/s a unit
    assert speeds[1:] == [(0, 0), (0, 0)]  # stop in mode 1, not the last speed kept
    assert node.counts["bad_commands"] == 2


@pytest.mark.parametrize(
    ("flag", "value"), [("--samples", "0"), ("--samples", "-2"), ("--rate", "nan")]
)
def test_encoders_read_refuses_values_that_would_print_nothing(flag, value, capsys):
    from dcl_hil.cli import main

    assert main(["encoders", "read", "--md49", "loop://", flag, value]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"dcl-hil: error: {flag}: must be") and "\n" not in err
