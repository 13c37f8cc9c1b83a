"""MD49 fault kinds in lockstep, seen by this project's MD49 driver: what each does to the board
as a host sees it, and that the driver's odometry loses no distance beyond what a fault hides.

The wheels roll at a constant rate from long before the start (the counters are far from 0, as on
a robot that has been driving), so the counts' truth at any latch time is known exactly.
"""

from __future__ import annotations

import math

import pytest

from dcl_hil.drivers.encoder import md49_protocol as p
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY
from dcl_hil.drivers.encoder.errors import EncoderTimeout
from dcl_hil.drivers.encoder.md49 import MD49
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.faults import FaultLog, FaultySerial, parse_schedule
from firmware_mocks.md49 import MD49Board
from tests.fault_odometry import integrate
from tests.md49_harness import lockstep

SCALE = 980 / (2 * math.pi)  # counts per output-shaft radian
STEP = 5e-4  # lockstep service period [s]


class Bench:
    """An MD49 behind its fault schedule, on a lockstep wire, polled by the project's driver."""

    def __init__(self, *entries: dict, rim: float = 0.5) -> None:
        # rolling since t = -10 s: the counters hold ~12 500 counts at the start
        self.wheels = AnalyticWheels.from_rim_speeds(rim, rim, t0=-10.0)
        self.log = FaultLog()
        schedule = parse_schedule([{"device": "md49", **e} for e in entries])
        self.board = FaultySerial(MD49Board(self.wheels), "md49", schedule, log=self.log)
        self.clock, port = lockstep(self.board, step=STEP)
        self.md49 = MD49(  # a failed transaction gives up after 4 × 50 ms (and 10 ms back-off)
            port, clock=lambda: self.clock.now, sleep=self.clock.advance, backoff=0.01,
            timeout=0.05, retries=1, reopen_attempts=1,
        )  # fmt: skip

    def at(self, t: float) -> None:
        self.clock.advance(max(t - self.clock.now, 0.0))

    def truth(self, t: float) -> int:
        """Motor 1's counts at `t` had nothing been reset: floor(angle · CPR / 2π)."""
        return math.floor(self.wheels.wheel_angles(t)[0] * SCALE)

    def poll(self, until: float, rate: float = 6.0) -> tuple[list, list[float]]:
        """read_encoders at `rate` until `until`: (samples, times of the polls that failed)."""
        samples, failed = [], []
        while self.clock.now < until:
            start = self.clock.now
            try:
                samples.append(self.md49.read_encoders())
            except EncoderTimeout:
                failed.append(start)
            self.at(start + 1.0 / rate)
        return samples, failed


def assert_no_distance_lost(bench: Bench, samples) -> None:
    total, gaps = integrate(samples)
    assert gaps == []
    first, last = samples[0], samples[-1]
    assert (first.left, last.left) == (
        bench.truth(first.device_time),
        bench.truth(last.device_time),
    )
    assert total == last.left - first.left


def test_no_reply_neither_answers_nor_acts_and_loses_no_distance():
    bench = Bench({"at": 1.0, "duration": 1.0, "kind": "no_reply"})
    samples, _ = bench.poll(0.8)  # the last poll at 5/6 s
    bench.md49.set_acceleration(3)  # heard: the board's default is 5
    bench.at(1.2)
    with pytest.raises(EncoderTimeout):
        bench.md49.volts()
    bench.md49.set_acceleration(9)  # unheard
    more, failed = bench.poll(3.0)
    assert failed and all(1.0 <= t < 2.0 for t in failed)
    assert bench.md49.get(p.Command.GET_ACCELERATION) == 3  # the SET was not acted on either
    assert bench.board.stats()["no_reply_host_bytes"] > 0
    assert_no_distance_lost(bench, samples + more)


def test_short_replies_are_misses_never_partial_decodes():
    bench = Bench({"at": 1.0, "duration": 1.0, "kind": "short_reply", "keep": 3})
    samples, _ = bench.poll(0.9)
    bench.at(1.05)
    assert bench.md49.volts() == 24  # a 1-byte reply fits in 3
    assert bench.md49.get(p.Command.GET_VI) == (24, 0, 0)  # exactly 3
    with pytest.raises(EncoderTimeout):
        bench.md49.read_encoders()  # 8 bytes cut to 3, every try
    more, failed = bench.poll(2.5)
    assert failed and all(1.0 <= t < 2.0 for t in failed)
    assert bench.board.stats()["short_reply_cut_bytes"] >= 5 * len(failed)
    assert_no_distance_lost(bench, samples + more)


def test_a_voltage_sag_sets_under_16v_and_the_motors_stop_until_it_recovers():
    bench = Bench({"at": 1.0, "duration": 1.0, "kind": "voltage", "volts": 15.0})
    bench.md49.set_speeds(200, 200)
    bench.at(1.05)
    assert (bench.md49.volts(), bench.md49.error()) == (15, p.ERR_UNDER_16V)
    bench.md49.set_speeds(200, 200)
    bench.at(1.5)  # the outputs ramp down to stop
    bench.md49.set_speeds(200, 200)
    assert bench.board.wheel_speed_targets(bench.clock.now) == (0.0, 0.0)
    bench.at(2.05)
    bench.md49.set_speeds(200, 200)
    assert (bench.md49.volts(), bench.md49.error()) == (24, 0)
    bench.at(2.5)
    bench.md49.set_speeds(200, 200)
    assert bench.board.wheel_speed_targets(bench.clock.now)[0] > 0  # ramping up again


def test_over_30v_locks_out_until_28v():
    bench = Bench(
        {"at": 0.5, "duration": 1.0, "kind": "voltage", "volts": 31.0},
        {"at": 1.0, "duration": 0.2, "kind": "voltage", "volts": 29.0},  # the latest wins
    )
    bench.at(1.1)
    assert (bench.md49.volts(), bench.md49.error()) == (29, p.ERR_OVER_30V)  # no release > 28 V
    bench.at(1.6)
    assert (bench.md49.volts(), bench.md49.error()) == (24, 0)


def test_a_motor_fault_is_latched_until_a_power_cycle():
    bench = Bench(
        {"at": 0.5, "duration": 0.2, "kind": "motor_fault", "motor": 2, "fault": "short"},
        {"at": 2.0, "duration": 0.5, "kind": "unplug"},
    )
    bench.md49.set_speeds(200, 200)
    bench.at(1.0)
    bench.md49.set_speeds(200, 200)
    assert bench.md49.error() == p.ERR_MOTOR2_SHORT  # the short is gone, the bit is not
    left, right = bench.board.wheel_speed_targets(bench.clock.now)
    assert left > 0 and right == 0.0
    bench.at(2.6)
    assert bench.md49.error() == 0


def test_timeout_fires_the_watchdog_now_unless_the_host_disabled_it():
    bench = Bench({"at": 0.5, "kind": "timeout"}, {"at": 1.5, "kind": "timeout"})
    bench.md49.set_speeds(200, 60)
    bench.at(0.4)
    assert bench.md49.speeds() == (200, 60)
    bench.at(0.55)
    assert bench.md49.speeds() == (128, 128)
    assert bench.board.timeouts == 1
    bench.md49.set_timeout(False)
    bench.md49.set_speeds(200, 60)
    bench.at(1.6)
    assert bench.md49.speeds() == (200, 60) and bench.board.timeouts == 1


def test_unplug_comes_back_in_the_power_on_state_and_odometry_does_not_jump():
    bench = Bench({"at": 2.0, "duration": 1.0, "kind": "unplug"})
    bench.md49.set_acceleration(9)
    bench.md49.set_mode(1)
    samples, failed = bench.poll(5.0)
    assert failed and all(2.0 <= t < 3.0 for t in failed)
    after = next(s for s in samples if s.device_time > 3.0)
    assert 0 <= after.left <= bench.truth(after.device_time) - bench.truth(3.0)  # from 0 again
    assert after.flags & DISCONTINUITY and bench.md49.discontinuities == 1
    assert bench.md49.get(p.Command.GET_ACCELERATION) == 5  # power-on defaults
    assert bench.md49.get(p.Command.GET_MODE) == 0
    total, gaps = integrate(samples)
    [(before, back)] = gaps  # the one interval the power cycle hides, and no jump
    hidden = bench.truth(back) - bench.truth(before)
    truth = bench.truth(samples[-1].device_time) - bench.truth(samples[0].device_time)
    assert abs(total - (truth - hidden)) <= 2  # floors of the counts from 0 and of the truth
    assert back - before < 1.0 + 2 / 6.0


def test_lockstep_collect_path_treats_a_long_silence_as_a_possible_power_cycle():
    """The bench's non-blocking path: start_read_encoders / collect each 1/6 s."""
    bench = Bench({"at": 2.0, "duration": 1.0, "kind": "unplug"})
    samples = []
    for k in range(30):
        bench.at(k / 6.0)
        if (s := bench.md49.collect()) is not None:
            samples.append(s)
        bench.md49.start_read_encoders()
        bench.at(k / 6.0 + 0.05)
        if (s := bench.md49.collect()) is not None:
            samples.append(s)
    _, gaps = integrate(samples)
    assert len(gaps) == 1 and gaps[0][0] < 2.0 < 3.0 < gaps[0][1]
    assert bench.md49.reader.misses >= 5


def test_the_fault_log_has_the_schedule_times():
    entries = [
        {"at": 0.3, "duration": 0.2, "kind": "no_reply"},
        {"at": 0.6, "kind": "timeout"},
        {"at": 0.7, "duration": 0.1, "kind": "voltage", "volts": 12.5},
    ]
    bench = Bench(*entries)
    bench.poll(1.0)
    got = [(e["kind"], e["phase"], e["t"]) for e in bench.board.fault_log]
    assert got == [
        ("no_reply", "start", 0.3),
        ("no_reply", "end", 0.5),
        ("timeout", "start", 0.6),
        ("timeout", "end", 0.6),
        ("voltage", "start", 0.7),
        ("voltage", "end", 0.8),
    ]
    assert bench.log.events[-1]["volts"] == 12.5


def test_a_brown_out_between_two_polls_is_caught_by_the_jump_check():
    """Power gone and back between polls (the port never failed, no poll missed): the counters
    restarted, and a delta no wheel can turn in Δt re-baselines instead of becoming a jump."""
    bench = Bench({"at": 1.05, "duration": 0.05, "kind": "unplug"})
    samples, failed = bench.poll(2.0)
    assert failed == []
    _, [(before, back)] = integrate(samples)
    assert before < 1.05 < 1.1 < back <= before + 1 / 6.0 + 0.01
    assert bench.md49.discontinuities == 1
