"""Lidar and wire fault kinds seen from outside, through the real OS endpoints (pty, RFC 2217):
by the unmodified `rplidar` package (only `serial.Serial` redirected to `serial_for_url`) where it
can see them, and by this project's `RPLidar`, which must get scanning again after each one.

Each test serves one `FaultySerial(RplidarA2)` with a schedule counted from the loop's start, and
compares what the client saw (on the loop's clock) with the schedule and the fault log."""

from __future__ import annotations

import contextlib
import itertools
import os
import threading
import time

import pytest
import serial
from rplidar_support import ROOM

from dcl_hil.drivers.rplidar import DeviceHealthError, DeviceTimeout, PortLost, RPLidar
from dcl_hil.drivers.rplidar import protocol as P
from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint
from firmware_mocks.faults import FaultySerial, parse_schedule
from firmware_mocks.rplidar_a2 import STALL_ERROR_CODE, RplidarA2

pytestmark = pytest.mark.realtime
PERIOD = 0.001  # the loop's service period: fault-log times must be within it of the schedule


class Served:
    """A faulty A2M8 on a pty (with `link`) and RFC 2217, served by a loop in a thread."""

    def __init__(self, entries, link=None):
        schedule = parse_schedule([{"device": "lidar", **e} for e in entries])
        self.device = FaultySerial(RplidarA2(ROOM), "lidar", schedule, seed=1)
        self.endpoint = SerialEndpoint(self.device, link=link)
        self.urls = dict(self.endpoint.endpoints)
        self.start = None  # time.monotonic() at the loop's time 0
        self.loop = RealtimeLoop(PERIOD)
        self.loop.add(self._service)
        self.thread = threading.Thread(target=self.loop.run, args=(30.0,), daemon=True)

    def _service(self, now):
        if self.start is None:
            self.start = time.monotonic() - now
        self.endpoint.service(now)

    def now(self) -> float:
        """The loop's clock (the schedule's)."""
        return time.monotonic() - self.start

    def wait_until(self, t: float) -> None:
        time.sleep(max(t - self.now(), 0.0))

    def __enter__(self):
        self.thread.start()
        while self.start is None:
            time.sleep(0.001)
        return self

    def __exit__(self, *exc):
        self.loop.stop()
        self.thread.join(2.0)
        self.endpoint.close()


def log_matches_schedule(served: Served, entries) -> None:
    starts = [e for e in served.device.fault_log if e["phase"] == "start"]
    assert [e["kind"] for e in starts] == [e["kind"] for e in entries]
    for event, entry in zip(starts, entries, strict=True):
        assert abs(event["t"] - entry["at"]) <= PERIOD


@pytest.fixture
def url_serial(monkeypatch):
    """Make `serial.Serial(port, baud, **kw)` in third-party code open any pyserial URL."""
    for_url, plain = serial.serial_for_url, serial.Serial

    def factory(port, baudrate=9600, **kw):
        url = isinstance(port, str) and "://" in port
        return (for_url if url else plain)(port, baudrate=baudrate, **kw)

    monkeypatch.setattr(serial, "Serial", factory)


WIRE = [
    {"at": 1.0, "duration": 0.4, "kind": "corrupt", "rate": 0.002},
    {"at": 1.6, "duration": 0.4, "kind": "drop", "rate": 0.002},
    {"at": 2.2, "duration": 0.4, "kind": "insert", "rate": 0.002},
    {"at": 2.8, "kind": "burst", "length": 400},
    {"at": 3.2, "duration": 0.6, "kind": "stall", "fifo": 64},
]


def test_our_driver_scans_through_every_wire_kind_on_the_pty():
    with Served(WIRE) as srv, RPLidar(srv.urls["pty"], clock=srv.now) as lidar:
        lidar.start_scan("Sensitivity")
        stamps, rejected = [], []
        for scan in lidar.iter_scans():
            stamps.append(scan.stamp)
            rejected.append(scan.rejected_bytes)
            if scan.stamp > 4.6:
                break
        stats = srv.device.stats()
    log_matches_schedule(srv, WIRE)
    for key in ("corrupted_bytes", "dropped_bytes", "inserted_bytes", "stall_held_bytes"):
        assert stats[key] > 0, key
    assert stats["burst_bytes"] == 400 and stats["stall_lost_bytes"] > 1000
    assert sum(rejected) > 400  # the decoder resynchronized past every kind
    gaps = [(a, b) for a, b in itertools.pairwise(stamps) if b - a > 0.4]
    assert len(gaps) == 1  # only the stall silences the stream
    (a, b), slack = gaps[0], 0.15  # a revolution is stamped at its last byte
    assert 3.2 - slack < a < 3.2 + 0.01 and 3.8 < b < 3.8 + slack
    assert sum(1 for t in stamps if t > 3.9) >= 5  # and it goes on after it


def their_error_time(srv: Served, match: str) -> float:
    """When the `rplidar` package (RFC 2217: it sets DTR, which a pty refuses) raised."""
    import rplidar

    lidar = rplidar.RPLidar(srv.urls["rfc2217"])
    try:
        with pytest.raises(rplidar.RPLidarException, match=match):
            for _ in lidar.iter_measurments():  # sic (0.9.2)
                if srv.now() > 6.0:
                    break
        return srv.now()
    finally:
        lidar.disconnect()


@pytest.mark.parametrize(
    ("entry", "match", "within"),
    [
        ({"kind": "corrupt", "duration": 2.0, "rate": 0.02}, r"flags|Check bit", 0.5),
        ({"kind": "stall", "duration": 2.0, "fifo": 0}, r"Wrong body size", 1.8),
    ],
)
def test_the_rplidar_package_sees_corruption_and_a_stall(url_serial, entry, match, within):
    entries = [{"at": 2.0, **entry}]  # its standard scan streams by ~1.3 s
    with Served(entries) as srv:
        t = their_error_time(srv, match)
    assert 2.0 < t < 2.0 + within  # a stall: its 1 s read timeout (and its backlog)


def test_health_warning_then_error_seen_by_both_clients_and_reset_recovers(url_serial):
    import rplidar

    entries = [
        {"at": 0.0, "duration": 1.0, "kind": "health", "status": "warning", "code": 5},
        {"at": 1.0, "duration": 1.0, "kind": "health", "status": "error", "code": 0x42},
    ]
    with Served(entries) as srv:
        theirs = rplidar.RPLidar(srv.urls["rfc2217"])
        try:
            # rplidar 0.9.2 reads the little-endian code big-endian (its bug, not the device's)
            assert theirs.get_health() == ("Warning", 5 << 8)
            srv.wait_until(1.05)
            assert theirs.get_health() == ("Error", 0x42 << 8)
        finally:
            theirs.disconnect()
        with RPLidar(srv.urls["pty"]) as lidar:
            with pytest.raises(DeviceHealthError) as exc:
                lidar.start_scan()
            assert exc.value.status == 2 and exc.value.error_code == 0x42
            lidar.reset()  # while the fault lasts, the unit finds it again
            assert lidar.health() == P.Health(2, 0x42)
            srv.wait_until(2.05)
            assert lidar.recover("Sensitivity").name == "Sensitivity"  # health checked: good
            assert len(next(lidar.iter_scans(1)).t) > 700
        log_matches_schedule(srv, entries)


def test_motor_stall_slows_the_scans_then_protection_stop_and_recovery():
    entries = [{"at": 2.0, "duration": 1.5, "kind": "motor_stall"}]
    with Served(entries) as srv, RPLidar(srv.urls["pty"], clock=srv.now) as lidar:
        lidar.start_scan("Sensitivity")
        next(lidar.iter_scans(1))  # spun up
        lidar.data_timeout = 0.5
        freq = []
        with pytest.raises(DeviceTimeout, match="motor"):
            for scan in lidar.iter_scans():
                freq.append((scan.stamp, scan.frequency_hz))
        slow = [f for t, f in freq if t > 2.1]
        assert min(f for t, f in freq if t < 1.9) > 9.0 and slow and min(slow) < 8.0
        assert slow == sorted(slow, reverse=True)  # slower and slower
        assert lidar.health() == P.Health(2, STALL_ERROR_CODE)
        srv.wait_until(3.55)  # the jam has cleared; Protection Stop lasts until RESET
        lidar.data_timeout = 3.0  # the motor spins up again
        lidar.recover()
        assert len(next(lidar.iter_scans(1)).t) > 700
    log_matches_schedule(srv, entries)


def test_reboot_ends_the_stream_with_a_banner_and_recover_restarts_it():
    entries = [{"at": 2.0, "kind": "reboot"}]
    with Served(entries) as srv, RPLidar(srv.urls["rfc2217"], clock=srv.now) as lidar:
        lidar.start_scan("Sensitivity")
        next(lidar.iter_scans(1))  # spun up
        lidar.data_timeout = 0.5
        with pytest.raises(DeviceTimeout):
            list(lidar.iter_scans())
        assert srv.device.device.pwm == 0  # power-on default: the motor is off
        lidar.data_timeout = 3.0  # the motor spins up again
        lidar.recover()
        assert len(next(lidar.iter_scans(1)).t) > 700
    log_matches_schedule(srv, entries)


def test_unplug_vanishes_the_pty_and_rfc2217_and_our_driver_recovers_on_the_link(tmp_path):
    link = tmp_path / "rplidar"
    entries = [{"at": 1.0, "duration": 1.0, "kind": "unplug"}]
    with Served(entries, link=link) as srv:
        pty, rfc = srv.urls["pty"], srv.urls["rfc2217"]
        assert os.readlink(link) == pty
        other = serial.serial_for_url(rfc, timeout=0.1, do_not_open=True)  # dropped at the unplug
        other.dtr = False  # asserted, it would stop the motor (A1 semantics, dtr_stops_motor)
        other.open()
        with RPLidar(str(link), clock=srv.now) as lidar:
            lidar.start_scan("Sensitivity")
            with pytest.raises(PortLost, match="recover"):
                list(lidar.iter_scans())
            t_lost = srv.now()
            assert 1.0 <= t_lost < 1.2
            assert not link.exists() and not os.path.exists(pty)
            with pytest.raises(serial.SerialException, match="refused"):
                serial.serial_for_url(rfc, timeout=0.1)
            with pytest.raises(serial.SerialException):
                for _ in range(20):
                    other.read(100)
            lidar.recover(wait=3.0)  # waits for the link, as for /dev/ttyUSB0
            assert srv.now() > 2.0 and os.readlink(link) == srv.endpoint.endpoints["pty"]
            assert len(next(lidar.iter_scans(1)).t) > 700
        with contextlib.closing(serial.serial_for_url(rfc, timeout=0.1)):
            pass  # the same TCP port again
        other.close()
    stats = srv.endpoint.stats()
    assert stats["unplugged"] == stats["replugged"] == 1
    assert stats["rfc2217_clients_unplugged"] == 1
    log_matches_schedule(srv, entries)
    assert not link.exists()  # removed on close


def test_keep_streaming_leaves_stale_bytes_for_the_next_host(url_serial):
    import rplidar

    entries = [{"at": 0.0, "kind": "keep_streaming"}]
    with Served(entries) as srv:
        with contextlib.closing(
            serial.serial_for_url(srv.urls["pty"], 115200, timeout=0.1)
        ) as first:
            first.write(P.encode_motor_pwm(660) + P.encode_express_scan(3))
            deadline = time.monotonic() + 3.0
            got = b""
            while len(got) < 2000 and time.monotonic() < deadline:
                got += first.read(1000)
            assert len(got) >= 2000  # scanning; this host goes without STOP
        time.sleep(0.6)  # ≈ 6 kB streamed meanwhile: the port's 4 KiB buffer keeps the oldest
        theirs = rplidar.RPLidar(srv.urls["rfc2217"])
        try:
            with pytest.raises(rplidar.RPLidarException, match=r"descriptor|Descriptor"):
                theirs.get_info()
        finally:
            theirs.disconnect()
        stats = srv.endpoint.stats()
        assert stats["stale_bytes"] == 4096 and stats["stale_lost_bytes"] > 0
        with contextlib.closing(serial.serial_for_url(srv.urls["pty"], 115200)) as again:
            again.write(P.encode_express_scan(3))  # a scan left running again
            time.sleep(0.05)
        time.sleep(0.5)
        with RPLidar(srv.urls["pty"]) as lidar:  # ours resynchronizes past them
            assert lidar.info().model == 0x28
            assert sum(lidar.rejected.values()) > 0
            lidar.start_scan("Sensitivity")
            assert len(next(lidar.iter_scans(1)).t) > 700
        assert srv.endpoint.stats()["stale_bytes"] > 4096
