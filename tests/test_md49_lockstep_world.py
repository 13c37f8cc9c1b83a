"""The loop the emulator runs: host commands → board → wheel speed targets → world → counts → host.

A stand-in world integrates `board.wheel_speed_targets(t)` every physics step (as PyBullet's wheel
joints would) and is the board's WheelSource; the driver polls and commands in lockstep without
ever advancing the clock itself.
"""

from __future__ import annotations

import math

import pytest

from dcl_hil.drivers.encoder.emg49 import Emg49Geometry, Odometer
from dcl_hil.drivers.encoder.md49 import MD49
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.md49 import MD49Board
from tests.md49_harness import lockstep

B = 0.34
RADIUS = 0.0625


def test_commanded_speeds_drive_the_world_and_come_back_as_odometry():
    world = AnalyticWheels()
    board = MD49Board(world)
    clock, port = lockstep(board, step=1e-3)
    clock.add_ticker(lambda now: world.set_rates(now, *board.wheel_speed_targets(now)))
    md49 = MD49(port, clock=lambda: clock.now, sleep=clock.advance)
    odo = Odometer(Emg49Geometry(track_width=B))
    md49.set_mode(1)
    md49.set_acceleration(10)
    results = []
    next_poll = 0.0
    while clock.now < 6.0:
        if clock.now >= next_poll and not md49.pending:
            md49.set_speeds(64, 96)  # re-sent every cycle: keeps the 2 s timeout alive
            md49.start_read_encoders()
            next_poll += 1 / 6
        clock.advance()
        ticks = md49.collect()
        if ticks is not None:
            results.append(odo.update(ticks))
    steady = [o for o in results[6:] if o is not None]
    full = 122 * 2 * math.pi / 60 * RADIUS  # rim speed at output 127
    v_left, v_right = full * 64 / 127, full * 96 / 127
    for o in steady:
        assert o.v == pytest.approx((v_left + v_right) / 2, abs=3 * 6 * 0.4e-3)
        assert o.w == pytest.approx((v_right - v_left) / B, abs=6 * 6 * 0.4e-3 / B)
    assert len(results) == 36
    assert md49.reader.misses == 0
    assert board.timeouts == 0


def test_the_serial_timeout_stops_the_world_when_the_host_goes_quiet():
    world = AnalyticWheels()
    board = MD49Board(world)
    clock, port = lockstep(board, step=2e-3)
    clock.add_ticker(lambda now: world.set_rates(now, *board.wheel_speed_targets(now)))
    md49 = MD49(port, clock=lambda: clock.now, sleep=clock.advance)
    md49.set_speeds(200, 200)
    clock.advance(1.0)
    assert world.rates[0] > 0
    clock.advance(1.5)
    assert world.rates == (0.0, 0.0)
    assert board.timeouts == 1
