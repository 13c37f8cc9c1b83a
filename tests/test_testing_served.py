"""`dcl_hil.testing`'s context managers: devices served in a background thread for a test, faults
injected at the device's time and seen from outside, the ground truth, nothing left behind."""

from __future__ import annotations

import os
import threading
import time

import pytest
import serial

from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar import RPLidar
from dcl_hil.errors import ConfigError
from dcl_hil.testing import emulated_can_node, emulated_md49, emulated_rplidar
from firmware_mocks.faults import Fault, make_fault

pytestmark = pytest.mark.realtime
SCAN_AT_660 = bytes([0xA5, 0xF0, 0x02, 0x94, 0x02, 0xC1, 0xA5, 0x20])
COUNTS_PER_M = 980 / (0.125 * 3.141592653589793)


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def arrivals(port: serial.SerialBase, seconds: float) -> list[tuple[float, int]]:
    """(wall time, bytes) of every read that got something, for `seconds`."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        data = port.read(4096)
        if data:
            out.append((time.monotonic(), len(data)))
    return out


@pytest.mark.parametrize("endpoint", ["pty", "rfc2217"])
def test_a_stall_is_silence_for_its_duration_then_the_stream_again(endpoint):
    with emulated_rplidar(seed=1) as lidar:
        port = serial.serial_for_url(getattr(lidar, endpoint), baudrate=115200, timeout=0.01)
        with port:
            if endpoint == "rfc2217":
                port.dtr = False  # (asserted on open, it stops an A2's motor; a pty has no DTR)
            port.write(SCAN_AT_660)
            assert sum(n for _, n in arrivals(port, 1.2)) > 1500  # streaming
            fault = lidar.inject("stall", duration=1.0, fifo=0)
            t_stall = time.monotonic()
            seen = arrivals(port, 1.6)
        log = lidar.fault_log
        stats = lidar.stats()
    during = sum(n for t, n in seen if 0.05 < t - t_stall < 0.95)
    after = sum(n for t, n in seen if t - t_stall > 1.05)
    # what was already on its way (a few records; a busy machine delivers it late) may still
    # come; without the stall, ≈ 9000 bytes would
    assert during < 500, f"{during} bytes during the stall"
    assert after > 1000  # and the stream comes back
    assert [(e["kind"], e["phase"]) for e in log] == [("stall", "start"), ("stall", "end")]
    assert log[0]["t"] == pytest.approx(fault.at) and log[1]["t"] == pytest.approx(fault.at + 1.0)
    assert stats["stall_lost_bytes"] > 5000 and stats["stall_held_bytes"] == 0


def test_a_scheduled_fault_starts_at_its_time_and_the_truth_tells_what_the_line_did():
    faults = [{"at": 1.5, "duration": 1.0, "kind": "corrupt", "rate": 0.05}]
    with emulated_rplidar(faults=faults) as lidar:
        with RPLidar(lidar.rfc2217) as driver:
            driver.start_scan("Standard")
            stamps = []
            for _ in driver.iter_scans():
                stamps.append(lidar.now())
                if stamps[-1] > 3.5:
                    break
        log = lidar.fault_log
        stats = lidar.stats()
        sent, wire = lidar.sent.data(), lidar.wire.data()
        during = lidar.sent.data(1.6, 2.4), lidar.wire.data(1.6, 2.4)
        before = lidar.sent.data(until=1.4), lidar.wire.data(until=1.4)
    assert [(e["t"], e["phase"]) for e in log] == [(1.5, "start"), (2.5, "end")]
    assert stats["corrupted_bytes"] > 0 and stats["device_bytes"] == len(sent) == len(wire)
    assert during[0] != during[1]  # the line carried other bytes than the device sent …
    assert before[0] == before[1]  # … but not before the fault
    assert len([t for t in stamps if t > 2.6]) >= 5  # the driver resynchronized and kept going


def test_the_md49_board_counts_what_the_wheels_turn_and_follows_commands():
    with emulated_md49(speed=(0.2, 0.3)) as board, MD49(board.pty, timeout=0.2) as md49:
        first = md49.read_encoders()
        time.sleep(0.4)
        second = md49.read_encoders()
        truth = board.counts()
        left_m, right_m = board.distance()
        assert right_m / left_m == pytest.approx(1.5, rel=1e-6)
        assert left_m == pytest.approx(0.2 * board.now(), rel=1e-6)
        assert 0 <= truth[0] - second.left < 30  # the register, a moment later
        md49.set_mode(1)
        md49.set_acceleration(10)
        md49.set_speeds(0, 0)  # a host takes over: the wheels stop
        time.sleep(0.5)
        still = board.distance()
        time.sleep(0.2)
        assert board.distance() == pytest.approx(still, abs=1e-9)
    assert (second.right - first.right) / (second.left - first.left) == pytest.approx(1.5, rel=0.1)


def test_nothing_outlives_the_with_block():
    fds, threads = open_fds(), threading.active_count()
    for manager in (emulated_rplidar, emulated_md49):
        with manager() as handle:
            assert os.path.exists(handle.pty)
            with serial.serial_for_url(handle.rfc2217, timeout=0.1) as port:
                port.write(b"\xa5\x25")
        assert not os.path.exists(handle.pty)  # the pty went with its master
    time.sleep(0.2)  # pyserial's RFC 2217 reader thread ends when its socket closes
    assert threading.active_count() == threads
    assert open_fds() == fds


def test_a_fault_log_file_is_written_and_closed(tmp_path):
    path = tmp_path / "log.jsonl"
    with emulated_rplidar(faults=[{"at": 0.0, "kind": "corrupt"}], fault_log=path):
        pass
    assert path.read_text().count('"phase": "start"') == 1


def test_a_failure_in_the_service_thread_is_raised_at_the_end_of_the_block():
    def broken(now):
        raise OSError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"), emulated_md49() as board:
        board.endpoint.service = broken
        time.sleep(0.1)


@pytest.mark.parametrize(
    ("manager", "options", "message"),
    [
        (emulated_rplidar, {"room": "6by4"}, "--room"),
        (emulated_rplidar, {"profile": "a3"}, "profile"),
        (emulated_rplidar, {"faults": [{"at": 1.0, "kind": "no_reply"}]}, r"faults\[0\].kind"),
        (emulated_rplidar, {"faults": [{"at": 1, "device": "md49", "kind": "no_reply"}]}, "md49"),
        (emulated_md49, {"speed": (9.0, 0.0)}, "--speed"),
        (emulated_md49, {"baudrate": 115200}, "baudrate"),
    ],
)
def test_bad_options_are_config_errors_naming_them(manager, options, message):
    fds = open_fds()
    with pytest.raises(ConfigError, match=message), manager(**options):
        pass
    assert open_fds() == fds


def test_faults_come_as_a_file_dicts_or_fault_objects(tmp_path):
    path = tmp_path / "faults.yaml"
    path.write_text("- {at: 0.0, device: md49, kind: drop, rate: 0.5}\n")
    fault = make_fault("insert", "md49", 0.0, 5.0, params={"rate": 0.25})
    for faults, kind in (
        (path, "drop"),
        ([fault], "insert"),
        ([{"at": 0, "kind": "drop"}], "drop"),
    ):
        with emulated_md49(faults=faults) as board:
            while not board.fault_log:
                time.sleep(0.01)
            assert board.fault_log[0]["kind"] == kind
    unchecked = Fault("burst", "md49", 0.0, duration=1.0)  # built by hand: checked again
    with (
        pytest.raises(ConfigError, match=r"faults\[0\].duration"),
        emulated_md49(faults=[unchecked]),
    ):
        pass


def test_inject_is_checked_like_a_schedule_entry():
    with emulated_rplidar() as lidar:
        with pytest.raises(ConfigError, match="rate"):
            lidar.inject("corrupt", rate=2.0)
        with pytest.raises(ConfigError, match="instant"):
            lidar.inject("burst", duration=1.0)
        lidar.inject("corrupt", rate=0.5)
        lidar.clear()
        assert [e["phase"] for e in lidar.fault_log] == ["start", "end"]


def test_the_link_points_at_the_pty(tmp_path):
    link = tmp_path / "ttyLIDAR"
    with emulated_rplidar(link=link) as lidar:
        assert lidar.link == str(link) and os.path.realpath(link) == lidar.pty
        with RPLidar(lidar.link) as driver:
            assert driver.info().model == 0x28


def test_the_can_node_is_heard_by_python_can_and_records_its_frames():
    import can

    with emulated_can_node(speed=(0.2, 0.3)) as node:
        bus = can.Bus(interface="slcan", channel=node.pty, bitrate=500000, sleep_after_open=0)
        try:
            got = [bus.recv(1.0) for _ in range(6)]
        finally:
            bus.shutdown()
        sent = node.sent.chunks()
        left, right = node.counts()
    ids = {m.arbitration_id for m in got if m is not None}
    assert 0x120 in ids
    assert {bytes(m.data) for m in got if m.arbitration_id == 0x120} <= {
        bytes(m.data) for m in sent
    }
    assert right / left == pytest.approx(1.5, rel=0.05)
