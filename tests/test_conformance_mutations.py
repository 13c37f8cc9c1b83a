"""Mutation test of `dcl-hil conformance`: a checker that passes a broken device is the very bug
the tool exists to catch.

Each row is one broken device — a mock subclass that breaks one rule, a fault set through the
mock's own hooks, or a link that breaks the line — and exactly the checks it must fail; every
other check must still pass (so a row also proves the checks are specific). The serial rows run
in lockstep (simulated time, the same probes and link code as in real time), which keeps the
whole table to seconds; `test_conformance_realtime.py` repeats two rows over real endpoints.
Each lidar and wire fault kind of the schedules is a row: the mock served through `FaultySerial`
with a one-entry schedule (`faulty`). `keep_streaming` acts only where a host can leave (a served
endpoint); its lockstep equivalent is the "left streaming by a previous host" row, which a
checker must pass.
Every MD49 and CAN fault kind of `firmware_mocks.faults` has a row: the device served with that
fault scheduled (`md49_with` / `can_with`), as `dcl-hil serve encoders --faults` would serve it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest
from conformance_mutants import (
    BadCapsuleChecksum,
    ExtendedIds,
    IgnoresPwm,
    IgnoresStop,
    LyingSampleRate,
    NoBanner,
    SampleRateTooLong,
    ShortVi,
    SkippingSeq,
    StandardWithCapsuleDescriptor,
)

from dcl_hil.conformance import PortLink, check_lidar, check_md49
from dcl_hil.conformance import can as can_checks
from dcl_hil.conformance import md49 as md49_checks
from dcl_hil.conformance.links import POLL
from dcl_hil.drivers.rplidar.protocol import encode_express_scan, encode_motor_pwm
from dcl_hil.transport.lockstep import SerialLink, lockstep_port
from dcl_hil.transport.wire import SimClock, TimedWire
from firmware_mocks.analytic_sources import AnalyticWheels, RectangularRoom
from firmware_mocks.can_encoder_node import CanEncoderNode
from firmware_mocks.faults import FaultyCanNode, FaultySerial, parse_schedule
from firmware_mocks.md49 import MD49Board
from firmware_mocks.rplidar_a2 import A2M8_LEGACY, RplidarA2

ROOM = RectangularRoom(6.0, 4.0, (2.5, 1.5, 0.3))
STEP = 0.005  # s of simulated time per lockstep service: bytes keep their exact arrival times


def lockstep(device) -> PortLink:
    return PortLink.wire(lockstep_port(device, step=STEP, timeout=POLL))


def unpaced(device) -> PortLink:
    """A link whose device→host bytes arrive 100× faster than the line allows (an emulator on
    a pty that does not pace its output)."""
    clock = SimClock(step=STEP)
    link = SerialLink(device, clock, "unpaced", timeout=POLL)
    link.rx = link.port.rx = TimedWire(device.baudrate * 100)
    clock.add_ticker(link.service)
    return PortLink.wire(link.port)


@dataclass(frozen=True)
class Row:
    name: str
    device: Callable[[], object]
    fails: frozenset[str] = field(default_factory=frozenset)
    link: Callable[[object], PortLink] = lockstep
    quick: bool = True

    def __str__(self) -> str:
        return self.name


# -- RPLIDAR ------------------------------------------------------------------------------
def faulty(*entries: dict, **kw):
    """An A2M8 served through `FaultySerial` with the schedule `entries` (device: lidar)."""
    schedule = parse_schedule([{"device": "lidar", **e} for e in entries])
    return lambda: FaultySerial(RplidarA2(ROOM, **kw), "lidar", schedule, seed=1)


def with_health(status: str, code: int):
    return faulty({"at": 0.0, "kind": "health", "status": status, "code": code})


def left_streaming():
    """An A2 a previous host left scanning (never sent STOP): the next host reads stale bytes."""
    dev = RplidarA2(ROOM)
    dev.receive(encode_motor_pwm(660) + encode_express_scan(3), 0.0)
    return dev


FAULT_AT = 1.72  # s: 0.16 s into the Sensitivity stream's data in the quick run (see below)
STREAMS = {"lidar.scan.sensitivity", "lidar.scan.standard"}
RATES = {"lidar.sample_rate.sensitivity", "lidar.sample_rate.standard", "lidar.scan_rate"}

LIDAR_ROWS = [
    Row("healthy A2M8", lambda: RplidarA2(ROOM), quick=False),
    Row("healthy A2M8 legacy firmware", lambda: RplidarA2(ROOM, profile=A2M8_LEGACY), quick=False),
    Row("left streaming by a previous host", left_streaming),
    Row("wrong reply length", lambda: SampleRateTooLong(ROOM), frozenset({"lidar.get_samplerate"})),
    Row(
        "wrong stream descriptor",
        lambda: StandardWithCapsuleDescriptor(ROOM),
        frozenset({"lidar.scan.standard", "lidar.sample_rate.standard"}),
    ),
    Row(
        "bad capsule checksum",
        lambda: BadCapsuleChecksum(ROOM),
        frozenset({"lidar.scan.sensitivity"}),
    ),
    Row(
        "lying sample rate",
        lambda: LyingSampleRate(ROOM),
        frozenset({"lidar.sample_rate.sensitivity"}),
    ),
    Row("ignores STOP", lambda: IgnoresStop(ROOM), frozenset({"lidar.stop"})),
    Row("ignores PWM", lambda: IgnoresPwm(ROOM), frozenset({"lidar.motor_control"})),
    Row("no boot banner", lambda: NoBanner(ROOM), frozenset({"lidar.reset"})),
    Row("health warning", with_health("warning", 0x0005), frozenset({"lidar.get_health"})),
    Row(
        "protection stop",
        with_health("error", 0x0010),
        frozenset(
            {"lidar.get_health", *STREAMS, *RATES}
            | {"lidar.stop", "lidar.request_ends_scan", "lidar.motor_control"}
        ),
    ),
    Row(
        "slow replies", lambda: RplidarA2(ROOM, reply_delay=0.6), frozenset({"lidar.reply_latency"})
    ),
    # one row per fault kind of the schedule, placed in the Sensitivity stream (data 1.57-2.37 s
    # of the quick run); wire rates low enough that a revolution loses one capsule, not its length
    *(
        Row(
            f"fault {e['kind']}",
            faulty({"at": FAULT_AT, **e}),
            frozenset({"lidar.scan.sensitivity"}),
        )
        for e in (
            {"kind": "corrupt", "duration": 0.4, "rate": 0.0005},
            {"kind": "drop", "duration": 0.4, "rate": 0.0005},
            {"kind": "insert", "duration": 0.4, "rate": 0.0005},
            {"kind": "burst", "length": 200},
        )
    ),
    Row(  # silent for 50 ms: whole records lost, so fewer samples than advertised
        "fault stall",
        faulty({"at": FAULT_AT, "duration": 0.05, "kind": "stall", "fifo": 0}),
        frozenset({"lidar.sample_rate.sensitivity"}),
    ),
    Row(  # slows during Sensitivity, stopped (Protection Stop) for the rest
        "fault motor_stall",
        faulty({"at": FAULT_AT, "kind": "motor_stall"}),
        frozenset({"lidar.scan.standard", "lidar.sample_rate.standard", "lidar.scan_rate"})
        | {"lidar.stop", "lidar.request_ends_scan", "lidar.motor_control"},
    ),
    *(
        Row(  # power-on defaults: the motor stays off until a host sets PWM again
            f"fault {kind}",
            faulty({"at": FAULT_AT, "kind": kind, **extra}),
            frozenset({*STREAMS, *RATES, "lidar.stop", "lidar.request_ends_scan"})
            | {"lidar.motor_control"},
        )
        for kind, extra in (("reboot", {}), ("unplug", {"duration": 1.0}))
    ),
    Row(
        "faster than the line",
        lambda: RplidarA2(ROOM, reply_delay=0.0005),
        frozenset({"lidar.line_rate"}),
        link=unpaced,
    ),
]


@pytest.mark.parametrize("row", LIDAR_ROWS, ids=str)
def test_lidar_checks_fail_exactly_where_the_device_breaks(row):
    report = check_lidar(row.link(row.device()), quick=row.quick)
    assert len(report.checks) >= 18
    failed = {c.name: c.detail for c in report.checks if not c.passed}
    assert set(failed) == row.fails, failed


# -- MD49 ---------------------------------------------------------------------------------
def md49_with(**entry):
    """An MD49 board served with one scheduled fault (`entry` as in a --faults file)."""
    return lambda: FaultySerial(MD49Board(), "md49", parse_schedule([{"device": "md49", **entry}]))


MOTION = {"md49.encoder_counting", "md49.timeout", "md49.timeout_disabled"}
# The probes' timeline in simulated time (quick run): the SET checks around 0.5 s, RESET
# ENCODERS and encoder counting from 1 s, the unattended 2 s watchdog wait from 3.3 s.

MD49_ROWS = [
    Row("healthy MD49", MD49Board, quick=False),
    Row("healthy MD49 at 9600 baud", lambda: MD49Board(baudrate=9600)),
    Row("truncated reply", ShortVi, frozenset({"md49.get_vi"})),
    Row("never times out", lambda: MD49Board(serial_timeout=math.inf), frozenset({"md49.timeout"})),
    Row(
        "battery below 16 V (voltage)",
        md49_with(at=0.0, kind="voltage", volts=15.0),
        frozenset({"md49.get_volts", "md49.get_error", *MOTION}),
        quick=False,
    ),
    Row(
        "supply above 30 V (voltage)",
        md49_with(at=0.0, kind="voltage", volts=31.0),
        frozenset({"md49.get_volts", "md49.get_error", "md49.encoder_counting", "md49.timeout"}),
    ),
    Row(
        "motor 1 tripped (motor_fault)",
        md49_with(at=0.0, kind="motor_fault", motor=1, fault="trip"),
        frozenset({"md49.get_error", "md49.encoder_counting"}),
    ),
    Row(
        "deaf for 0.3 s (no_reply): SET commands unheard, not only unanswered",
        md49_with(at=0.5, duration=0.3, kind="no_reply"),
        frozenset({"md49.set_speed_1", "md49.set_acceleration"}),
    ),
    Row(
        "silent board (no_reply)",
        md49_with(at=0.0, kind="no_reply"),
        frozenset(md49_checks.CHECKS) - {"md49.timeout_disabled"},  # not in a quick run
    ),
    Row(
        "replies cut to 1 byte (short_reply)",
        md49_with(at=0.0, kind="short_reply", keep=1),
        frozenset(
            {"md49.get_encoder_1", "md49.get_encoder_2", "md49.get_encoders", "md49.get_vi"}
            | {"md49.reset_encoders", "md49.encoder_counting", "md49.timeout"}
        ),
    ),
    Row(
        "watchdog fires early (timeout)",
        md49_with(at=4.0, kind="timeout"),
        frozenset({"md49.timeout"}),
    ),
    Row(
        "power cycled during encoder counting (unplug)",
        md49_with(at=1.0, duration=0.3, kind="unplug"),
        frozenset({"md49.reset_encoders", "md49.encoder_counting"}),
    ),
    Row(
        "faster than the line",
        lambda: MD49Board(turnaround=0.0002),
        frozenset({"md49.line_rate"}),
        link=unpaced,
    ),
]


@pytest.mark.parametrize("row", MD49_ROWS, ids=str)
def test_md49_checks_fail_exactly_where_the_board_breaks(row):
    board = row.device()
    report = check_md49(row.link(board), baudrate=board.baudrate, quick=row.quick)
    assert len(report.checks) >= 26
    failed = {c.name: c.detail for c in report.checks if not c.passed}
    assert set(failed) == row.fails, failed


# -- CAN node (it speaks unasked: its checks judge what was heard) ------------------------
def heard(node: CanEncoderNode, events=(), duration: float = can_checks.DURATION):
    """What a bus listener hears from `node` over `duration` s, with `events` = [(t, fault)]."""
    frames, pending = [], sorted(events, key=lambda e: e[0])
    for t in np.arange(0.0, duration, 0.001):
        while pending and pending[0][0] <= t:
            pending.pop(0)[1](node, float(t))
        frames += node.transmit(float(t))
    for msg in frames:
        msg.timestamp += 0.25e-3  # the frame's time on a 500 kbit/s bus
    return frames


def wheels():
    return AnalyticWheels.from_rim_speeds(0.2, 0.3)


def can_with(**entry):
    """A CAN node served with one scheduled fault (`entry` as in a --faults file)."""
    schedule = parse_schedule([{"device": "can", **entry}])
    return lambda: FaultyCanNode(CanEncoderNode(wheels()), schedule)


TICKS = {f"can.wheel_ticks.{c}" for c in ("frames", "period", "seq", "signals", "counts")}
CAN_ROWS = [
    ("healthy node", lambda: CanEncoderNode(wheels()), (), set()),
    ("seq skips", lambda: SkippingSeq(wheels()), (), {"can.wheel_ticks.seq"}),
    ("extended IDs", lambda: ExtendedIds(wheels()), (), TICKS),
    (
        "3 frames dropped (drop)",
        can_with(at=1.2, duration=0.5, kind="drop", rate=1.0),
        (),
        {"can.wheel_ticks.seq"},
    ),
    (
        "adapter FIFO of 1 frame overflows (stall)",
        can_with(at=1.2, duration=0.5, kind="stall", fifo=1),
        (),
        {"can.wheel_ticks.seq"},
    ),
    (
        "bus off",
        can_with(at=1.2, duration=0.5, kind="bus_off"),
        (),
        {"can.wheel_ticks.seq", "can.wheel_status.flags"},
    ),
    (
        "counter reset",
        can_with(at=1.5, kind="counter_reset"),
        (),
        {"can.wheel_ticks.counts", "can.wheel_status.flags"},
    ),
    (
        "reboot",
        can_with(at=1.45, kind="reboot"),  # counts restart too, but within what a wheel turns
        (),
        {"can.wheel_ticks.seq"}
        | {"can.wheel_status.seq", "can.wheel_status.uptime", "can.wheel_status.period"},
    ),
    # What a listener cannot tell without the node's clock or the wheels' truth: a stall its
    # adapter buffers whole, frames late by a constant delay, counters frozen for a while. These
    # rows pin that down (a check that starts catching them must be added to these rows).
    ("stall held in the FIFO", can_with(at=1.2, duration=0.5, kind="stall"), (), set()),
    ("frames 50 ms late", can_with(at=0.0, kind="late", delay=0.05), (), set()),
    ("counters stuck for 1 s", can_with(at=1.0, duration=1.0, kind="stuck"), (), set()),
    (
        "encoder fault flag",
        lambda: CanEncoderNode(wheels()),
        [(0.0, lambda n, t: n.set_encoder_fault(True, False))],
        {"can.wheel_status.flags"},
    ),
]


@pytest.mark.parametrize(
    ("name", "make", "events", "fails"), CAN_ROWS, ids=[r[0] for r in CAN_ROWS]
)
def test_can_checks_fail_exactly_where_the_node_breaks(name, make, events, fails):
    results = can_checks.judge(heard(make(), events), can_checks.DURATION)
    assert [r.name for r in results] == list(can_checks.CHECKS)
    failed = {r.name: r.detail for r in results if not r.passed}
    assert set(failed) == fails, failed


def test_can_silence_fails_every_check_saying_what_to_check():
    results = can_checks.judge([], 2.0)
    assert len(results) == len(can_checks.CHECKS) and not any(r.passed for r in results)
    assert all("bitrate" in r.detail and "power" in r.detail for r in results)
