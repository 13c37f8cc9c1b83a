"""The fault-schedule core: validation, exact timing, determinism, and nothing lost uncounted."""

from __future__ import annotations

import functools
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dcl_hil.errors import ConfigError
from firmware_mocks.faults import FaultLog, FaultySerial, parse_schedule
from firmware_mocks.faults.kinds import KINDS, kinds_of


class Counter:
    """A device that puts byte k (mod 256) on its UART at t = k · 1 ms, and logs its hooks."""

    baudrate = 115200

    def __init__(self) -> None:
        self.k = 0
        self.received: list[tuple[bytes, float]] = []
        self.hooks: list[tuple[str, str, float]] = []

    def receive(self, data: bytes, t: float) -> None:
        self.received.append((data, t))

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        out = []
        while self.k * 1e-3 <= t:
            out.append((self.k * 1e-3, bytes([self.k % 256])))
            self.k += 1
        return out

    def set_dtr(self, level: bool, t: float) -> None:
        pass

    def fault_started(self, fault, t: float) -> None:
        self.hooks.append((fault.kind, "start", t))

    def fault_ended(self, fault, t: float) -> None:
        self.hooks.append((fault.kind, "end", t))


def run(schedule, steps, seed=0):
    """Service a `Counter` at the given times; (chunks handed on, wrapper)."""
    dev = FaultySerial(Counter(), "lidar", parse_schedule(schedule), seed=seed)
    out = []
    for t in steps:
        out.extend(dev.transmit(t))
    return out, dev


def conserved(dev: FaultySerial) -> bool:
    s = dev.stats()
    lost = s["dropped_bytes"] + s["stall_lost_bytes"] + s["unplugged_device_bytes"]
    added = s["inserted_bytes"] + s["burst_bytes"]
    return s["device_bytes"] - lost + added == s["handed_on_bytes"] + dev.held


@functools.cache
def serviced_every_ms() -> bytes:
    out, _ = run(SCHEDULE, [k * 1e-3 for k in range(1001)], seed=7)
    return b"".join(d for _, d in out)


SCHEDULE = [
    {"at": 0.1, "duration": 0.2, "device": "lidar", "kind": "corrupt", "rate": 0.3},
    {"at": 0.15, "duration": 0.2, "device": "lidar", "kind": "drop", "rate": 0.2},
    {"at": 0.2, "duration": 0.1, "device": "lidar", "kind": "insert", "rate": 0.1},
    {"at": 0.5, "duration": 0.1, "device": "lidar", "kind": "stall", "fifo": 20},
    {"at": 0.7, "device": "lidar", "kind": "burst", "length": 9},
    {"at": 0.8, "duration": 0.05, "device": "lidar", "kind": "unplug"},
]


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=30))
def test_same_bytes_however_the_stream_is_serviced(cuts):
    chunked, dev = run(SCHEDULE, [*sorted(cuts), 1.0], seed=7)
    assert b"".join(d for _, d in chunked) == serviced_every_ms()

    assert conserved(dev)


def test_each_kind_acts_in_its_window_and_is_counted():
    out, dev = run(SCHEDULE, [k * 1e-3 for k in range(1001)], seed=3)
    s = dev.stats()
    assert s["device_bytes"] == 1001
    assert s["corrupted_bytes"] > 0 and s["dropped_bytes"] > 0 and s["inserted_bytes"] > 0
    assert s["burst_bytes"] == 9
    assert s["stall_held_bytes"] == 20 and s["stall_lost_bytes"] == 100 - 20
    assert s["unplugged_device_bytes"] == sum(0.8 <= k * 1e-3 < 0.8 + 0.05 for k in range(1001))
    assert conserved(dev)
    times = [t for t, _ in out]
    assert times == sorted(times)
    clean = [d for t, d in out if t < 0.1 or 0.35 <= t < 0.5 or t >= 0.86]
    assert all(len(d) == 1 for d in clean)  # untouched bytes pass one by one
    # nothing handed on with a ready time inside the stall; the FIFO goes at its end
    assert not [t for t, _ in out if 0.5 <= t < 0.6]
    assert (0.6, bytes(range(244, 256)) + bytes(range(8))) in out
    assert [len(d) for t, d in out if t == 0.7] == [9]  # the burst, alone at its time
    # unplugged: the host's bytes reach nothing, and the device was told
    assert dev.device.hooks == [("unplug", "start", 0.8), ("unplug", "end", pytest.approx(0.85))]


def test_log_has_one_start_and_end_per_fault_at_the_schedule_times(tmp_path):
    path = tmp_path / "faults.jsonl"
    log = FaultLog(path)
    dev = FaultySerial(Counter(), "lidar", parse_schedule(SCHEDULE), log=log, t0=2.0)
    for k in range(3001):
        dev.transmit(k * 1e-3)
    log.close()
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert lines == log.events == dev.fault_log
    starts = [(e["kind"], e["t"]) for e in lines if e["phase"] == "start"]
    assert starts == [(f["kind"], f["at"]) for f in SCHEDULE]
    ends = {e["kind"]: e["t"] for e in lines if e["phase"] == "end"}
    assert ends["corrupt"] == pytest.approx(0.3) and ends["burst"] == 0.7
    assert lines[0] == {
        "t": 0.1,
        "phase": "start",
        "device": "lidar",
        "robot": None,
        "kind": "corrupt",
        "rate": 0.3,
    }


def test_inject_and_clear_from_python():
    dev = FaultySerial(Counter(), "lidar")
    dev.transmit(0.01)
    dev.inject("stall", 0.01, fifo=1000)
    assert dev.transmit(0.05) == []
    dev.inject("health", 0.05, status="warning", code=7)
    dev.clear(0.05)
    out = dev.transmit(0.05)
    assert out == [(0.05, bytes(range(11, 51)))]
    assert dev.device.hooks == [("health", "start", 0.05), ("health", "end", 0.05)]
    assert [(e["kind"], e["phase"]) for e in dev.fault_log] == [
        ("stall", "start"),
        ("health", "start"),
        ("stall", "end"),
        ("health", "end"),
    ]
    with pytest.raises(ConfigError, match=r"fault\.rate: 2 must be <= 1"):
        dev.inject("drop", 0.06, rate=2)


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ({"device": "lidar", "kind": "stall"}, r"f\.yaml\[0\]\.at: is required"),
        ({"at": -1, "device": "lidar", "kind": "stall"}, r"\[0\]\.at: -1 must be >= 0"),
        ({"at": 0, "device": "gps", "kind": "stall"}, r"\[0\]\.device: 'gps' is not one of"),
        ({"at": 0, "device": "lidar", "kind": "bus_off"}, r"\[0\]\.kind: 'bus_off' is not a lidar"),
        ({"at": 0, "device": "lidar", "kind": "corrupt", "rate": 1.5}, r"\[0\]\.rate: 1.5 must"),
        ({"at": 0, "device": "lidar", "kind": "corrupt", "rat": 0.1}, r"\[0\]\.rat: not a param"),
        ({"at": 0, "device": "lidar", "kind": "burst", "duration": 1}, r"instant and takes no"),
        ({"at": 0, "device": "lidar", "kind": "stall", "duration": 0}, r"duration: 0 must be >"),
        ({"at": 0, "device": "lidar", "kind": "health", "status": "bad"}, r"\.status: 'bad' is"),
        ({"at": 0, "device": "md49", "kind": "short_reply", "keep": 1.5}, r"keep: 1.5 .* integer"),
        ({"at": 0, "device": "lidar", "kind": "stall", "robot": "r1"}, r"\.robot: only"),
        ("stall at 0", r"f\.yaml\[0\]: expected a mapping"),
    ],
)
def test_bad_entries_name_the_field(entry, message):
    with pytest.raises(ConfigError, match=message):
        parse_schedule([entry], "f.yaml")


def test_robots_are_checked_where_there_are_several():
    entry = {"at": 0, "device": "md49", "kind": "timeout", "robot": "robot3"}
    with pytest.raises(ConfigError, match=r"\[0\]\.robot: 'robot3' is not one of robot1, robot2"):
        parse_schedule([entry], robots=("robot1", "robot2"))
    assert parse_schedule([{**entry, "robot": "robot2"}], robots=("robot1", "robot2"))


def test_every_device_has_the_kinds_the_issue_names():
    assert set(kinds_of("lidar")) >= {
        "corrupt",
        "drop",
        "insert",
        "stall",
        "burst",
        "health",
        "motor_stall",
        "reboot",
        "unplug",
        "keep_streaming",
    }
    assert set(kinds_of("md49")) >= {
        "corrupt",
        "drop",
        "insert",
        "stall",
        "burst",
        "no_reply",
        "short_reply",
        "voltage",
        "motor_fault",
        "timeout",
    }
    assert set(kinds_of("can")) >= {"drop", "bus_off", "reboot", "counter_reset", "stuck", "late"}
    assert all(k.summary for k in KINDS.values())
