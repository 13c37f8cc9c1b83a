"""The MD49 board mock: byte-exact replies, modes and turn, ramps, timeout, errors, counters."""

from __future__ import annotations

import math

import pytest

from dcl_hil.drivers.encoder import md49_protocol as p
from dcl_hil.drivers.encoder.md49_protocol import Command as C
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.device import SerialDevice
from firmware_mocks.faults import FaultySerial
from firmware_mocks.md49 import TICK, MD49Board
from tests.md49_harness import StaticWheels, lockstep

COUNT = 2 * math.pi / 980  # one count of output-shaft angle


def exchange(board, request: bytes, reply_len: int, host_baud: int = 38400) -> bytes:
    clock, port = lockstep(board, host_baud=host_baud)
    port.write(request)
    data = port.read(reply_len)
    clock.advance(0.01)
    assert port.read(1) == b""  # nothing beyond the documented length
    return data


def test_it_is_a_serial_device():
    assert isinstance(MD49Board(), SerialDevice)


def test_get_volts_answers_0x18_at_24_v():
    assert exchange(MD49Board(volts=24.0), b"\x00\x26", 1) == b"\x18"


def test_get_encoders_for_980_and_minus_980_is_byte_exact():
    wheels = StaticWheels(980.5 * COUNT, -979.5 * COUNT)
    assert exchange(MD49Board(wheels), b"\x00\x25", 8) == bytes.fromhex("000003D4FFFFFC2C")


@pytest.mark.parametrize("command", sorted(p.REPLY_LENGTH))
def test_every_get_returns_exactly_its_reply_length(command):
    data = exchange(MD49Board(), p.encode(command), p.REPLY_LENGTH[command])
    assert len(data) == p.REPLY_LENGTH[command]


def test_set_commands_get_no_reply():
    board = MD49Board()
    clock, port = lockstep(board)
    for command in C:
        if command not in p.REPLY_LENGTH:
            port.write(p.encode(command, 1 if command in p.WITH_DATA else None))
    clock.advance(0.05)
    assert port.read(1) == b""
    assert board.parser.commands == 9


def test_counts_floor_the_float_angle_so_reverse_has_no_double_bin():
    board = MD49Board(StaticWheels(-0.2 * COUNT, 0.2 * COUNT))
    assert board.counts(0.0) == (-1, 0)  # int() would give (0, 0)


def test_counters_wrap_across_plus_minus_2_31():
    wheels = StaticWheels((2**31 - 1 + 0.5) * COUNT, 0.0)
    board = MD49Board(wheels)
    assert board.counts(0.0)[0] == 2**31 - 1
    wheels.angles = ((2**31 + 2.5) * COUNT, 0.0)
    assert board.counts(0.0)[0] == -(2**31) + 2
    assert exchange(board, b"\x00\x23", 4) == bytes.fromhex("80000002")


def test_reset_encoders_zeroes_both_and_counting_continues():
    wheels = StaticWheels(100.5 * COUNT, 50.5 * COUNT)
    board = MD49Board(wheels)
    board.receive(b"\x00\x35", 1.0)
    assert board.counts(1.0) == (0, 0)
    wheels.angles = (110.5 * COUNT, 40.5 * COUNT)
    assert board.counts(1.1) == (10, -10)


def settle(board, t0: float, data: bytes, duration: float = 5.0) -> float:
    board.receive(data, t0)
    board.wheel_speed_targets(t0 + duration)
    return t0 + duration


def test_mode_0_full_forward_reaches_rated_speed_and_stop_is_128():
    board = MD49Board()
    board.receive(b"\x00\x38", 0.0)  # no serial timeout for this test
    t = settle(board, 0.0, b"\x00\x31\xff\x00\x32\x00")
    left, right = board.wheel_speed_targets(t)
    assert left == pytest.approx(122 * 2 * math.pi / 60)
    assert right == pytest.approx(-122 * 2 * math.pi / 60 * 128 / 127)
    t = settle(board, t, b"\x00\x31\x80\x00\x32\x80")
    assert board.wheel_speed_targets(t) == (0.0, 0.0)


def test_mode_1_is_signed_and_0x00_data_is_stop():
    board = MD49Board()
    board.receive(b"\x00\x38\x00\x34\x01", 0.0)
    t = settle(board, 0.0, b"\x00\x31\x7f\x00\x32\x80")
    assert tuple(board.output) == (127, -128)
    t = settle(board, t, b"\x00\x31\x00\x00\x32\x00")
    assert tuple(board.output) == (0, 0)


@pytest.mark.parametrize(
    ("mode", "speed", "turn", "expected"),
    [
        (3, 50, 20, (30, 70)),  # forward: motor1 = speed - turn, motor2 = speed + turn
        (3, -50, 20, (-30, -70)),  # reverse: motor1 = speed + turn, motor2 = speed - turn
        (3, 120, 20, (87, 127)),  # saturation keeps the difference of 40
        (3, -120, 20, (-88, -128)),
        (2, 178, 148, (30, 70)),  # unsigned: 178 = +50, 148 = +20
    ],
)
def test_turn_mixing_follows_the_documented_rule(mode, speed, turn, expected):
    board = MD49Board()
    board.receive(bytes((0, 0x38, 0, 0x34, mode)), 0.0)
    s, tr = p.speed_byte(speed, mode), p.speed_byte(turn, mode)
    board.receive(bytes((0, 0x31, s, 0, 0x32, tr)), 0.0)
    assert board.targets() == expected


def test_turn_sign_is_configurable():
    board = MD49Board(turn_sign=-1)
    board.receive(bytes((0, 0x34, 3, 0, 0x31, 50, 0, 0x32, 20)), 0.0)
    assert board.targets() == (70, 30)


@pytest.mark.parametrize(
    ("accel", "start", "end", "steps"),
    [(1, 0, 255, 255), (2, 127, 255, 64), (3, 80, 0, 27), (5, 0, 255, 51), (10, 255, 0, 26)],
)
def test_acceleration_ramp_matches_the_documented_table(accel, start, end, steps):
    board = MD49Board()
    board.receive(bytes((0, 0x38, 0, 0x33, accel, 0, 0x31, start)), 0.0)
    board.wheel_speed_targets(5.0)
    t0 = 5.0 + 0.3 * TICK  # off the 16 ms grid
    board.receive(bytes((0, 0x31, end)), t0)
    target = end - 128
    t = t0
    while board.output[0] != target:
        t += TICK / 8
        board.wheel_speed_targets(t)
    # the output reaches the target at the `steps`-th 16 ms tick after the command
    assert (steps - 1) * TICK < t - t0 <= steps * TICK + TICK / 8


def test_serial_timeout_stops_the_motors_after_2_s_and_resets_the_registers():
    board = MD49Board()
    board.receive(b"\x00\x33\x0a\x00\x31\xff\x00\x32\xff", 0.0)
    assert board.wheel_speed_targets(1.99)[0] > 0
    board.receive(b"\x00\x2d", 1.99)  # any valid command refreshes the timer
    assert board.wheel_speed_targets(3.9)[0] > 0
    assert board.wheel_speed_targets(4.0) == (0.0, 0.0)
    assert (board.speed1, board.speed2, board.timeouts) == (128, 128, 1)


def test_disable_timeout_keeps_driving():
    board = MD49Board()
    board.receive(b"\x00\x38\x00\x31\xff", 0.0)
    assert board.wheel_speed_targets(60.0)[0] > 0
    board.receive(b"\x00\x39", 60.0)
    assert board.wheel_speed_targets(62.1)[0] == 0.0


def test_unknown_commands_do_not_refresh_the_timeout():
    board = MD49Board()
    board.receive(b"\x00\x31\xff", 0.0)
    board.receive(b"\x00\x7f", 1.5)
    assert board.wheel_speed_targets(2.01) == (0.0, 0.0)
    assert board.parser.rejected == {"unknown_command": 2}


def test_undervoltage_and_latched_faults_set_error_bits_and_stop_outputs():
    board = MD49Board()
    faulty = FaultySerial(board, "md49")
    board.receive(b"\x00\x38\x00\x31\xff\x00\x32\xff", 0.0)
    faulty.inject("voltage", 0.0, duration=0.1, volts=15.0)
    assert exchange(board, b"\x00\x2d", 1) == b"\x80"
    assert board.targets() == (0, 0)
    faulty.inject("voltage", 0.05, duration=0.01, volts=17.0)
    assert board.error_byte == p.ERR_UNDER_16V  # releases only at 18 V
    faulty.transmit(0.2)  # both sags over: back at the nominal 24 V
    assert (board.volts, board.error_byte) == (24.0, 0)
    faulty.inject("motor_fault", 0.2, duration=0.1, motor=2, fault="trip")
    faulty.transmit(0.5)
    assert board.error_byte == 0x08  # latched: the end of the fault does not clear it
    assert board.targets() == (127, 0)


def test_swap_and_invert_map_motors_to_wheels():
    board = MD49Board(swap=True, invert=(True, False))
    board.receive(b"\x00\x38\x00\x33\x0a\x00\x31\xff\x00\x32\x80", 0.0)
    left, right = board.wheel_speed_targets(2.0)
    assert left == 0.0
    assert right == pytest.approx(-122 * 2 * math.pi / 60)  # motor 1, inverted, is the right wheel


def test_own_integration_counts_what_the_motors_turned():
    board = MD49Board()  # no wheel source: the board integrates its own speeds
    board.receive(b"\x00\x38\x00\x33\x0a\x00\x31\xff\x00\x32\x01", 0.0)
    board.wheel_speed_targets(0.5)
    c0 = board.counts(0.5)
    c1 = board.counts(1.5)
    rate = 122 / 60 * 980
    assert c1[0] - c0[0] == pytest.approx(rate, abs=1)
    assert c1[1] - c0[1] == pytest.approx(-rate, abs=1)


def test_regulator_off_follows_a_first_order_lag_to_no_load_speed():
    board = MD49Board(motor_tau=0.1)
    board.receive(b"\x00\x38\x00\x36\x00\x33\x0a\x00\x31\xff", 0.0)
    full = 143 * 2 * math.pi / 60
    ramp_end = 13 * TICK  # 127 units at 10 per tick
    w_end = board.wheel_speed_targets(ramp_end)[0]
    assert 0 < w_end < 0.9 * full  # power is applied at once, speed lags
    w = board.wheel_speed_targets(ramp_end + 0.1)[0]
    assert full - w == pytest.approx((full - w_end) * math.exp(-1.0), rel=1e-9)
    assert board.wheel_speed_targets(ramp_end + 2.0)[0] == pytest.approx(full, rel=1e-6)


def test_wheel_source_rates_become_counts():
    wheels = AnalyticWheels.from_rim_speeds(0.5, -0.25)
    board = MD49Board(wheels)
    counts = board.counts(2.0)
    per_m = 980 / (math.pi * 0.125)
    assert counts == (math.floor(1.0 * per_m), math.floor(-0.5 * per_m))


def test_a_host_at_the_wrong_baud_gets_no_valid_reply():
    board = MD49Board(StaticWheels(980.5 * COUNT, 0.0), baudrate=38400)
    _clock, port = lockstep(board, host_baud=9600)
    port.write(b"\x00\x25")
    data = port.read(8)
    assert data != bytes.fromhex("000003D400000000")
    assert board.parser.commands == 0  # the board saw garbage, not GET ENCODERS


def test_replies_are_paced_at_the_line_rate_after_the_turnaround():
    board = MD49Board(turnaround=1e-3)
    clock, port = lockstep(board, step=1e-5)
    t0 = clock.now
    port.write(b"\x00\x25")
    assert len(port.read(8)) == 8
    wire = 10 * 10 / 38400
    assert port.last_arrival_time() - t0 == pytest.approx(wire + 1e-3, abs=2e-5)


def test_a_host_flooding_get_encoders_overflows_the_line_instead_of_queueing_forever():
    from dcl_hil.transport.lockstep import LINE_BACKLOG_S, SerialLink
    from dcl_hil.transport.wire import SimClock

    clock = SimClock(step=1e-3)
    link = SerialLink(MD49Board(StaticWheels(1.0, -1.0)), clock, "md49-flood")
    clock.add_ticker(link.service)
    requests = 4000  # 2.1 s of requests at 38400 ask for 8.3 s of replies
    link.port.write(bytes([0x00, C.GET_ENCODERS]) * requests)
    backlog = 0.0
    got = bytearray()
    while clock.now < 3.0:
        clock.advance()
        backlog = max(backlog, link.rx.line_free_at - clock.now)
        got += link.port.read(link.port.in_waiting) if link.port.in_waiting else b""
    assert backlog <= LINE_BACKLOG_S + 0.01
    assert link.line_overrun_bytes > 0
    assert link.rx.bytes_sent + link.line_overrun_bytes == 8 * requests  # every reply accounted
    clock.advance(LINE_BACKLOG_S + 0.1)  # the board has long answered; the line drains
    got += link.port.read(link.port.in_waiting)
    assert len(got) == link.rx.bytes_sent and got == got[:8] * (len(got) // 8)  # whole replies
