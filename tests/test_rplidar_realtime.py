"""Real-time conformance: the mock served on a pty and RFC 2217, read by our driver, by the
third-party `rplidar` and `pyrplidar` packages (their own code; only `serial.Serial` is
redirected to `serial_for_url`), and by the CLI in a subprocess."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import serial
from rplidar_support import ROOM

from dcl_hil.drivers.rplidar import DeviceTimeout, RPLidar
from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint
from firmware_mocks.rplidar_a2 import RplidarA2

pytestmark = pytest.mark.realtime
REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture
def served():
    dev = RplidarA2(ROOM)
    endpoint = SerialEndpoint(dev)
    loop = RealtimeLoop(0.001)
    loop.add(endpoint.service)
    thread = threading.Thread(target=loop.run, args=(60.0,), daemon=True)
    thread.start()
    yield dev, endpoint.endpoints
    loop.stop()
    thread.join(2.0)
    endpoint.close()


@pytest.fixture
def url_serial(monkeypatch):
    """Make `serial.Serial(port, baud, **kw)` in third-party code open any pyserial URL."""
    for_url = serial.serial_for_url

    def factory(port, baudrate=9600, **kw):
        return for_url(port, baudrate=baudrate, **kw)

    monkeypatch.setattr(serial, "Serial", factory)


def check_points(angle_cw_deg, dist_mm) -> None:
    """Points (device angle CW in degrees, distance mm) lie on the room's walls."""
    angle = np.asarray(angle_cw_deg, float)
    dist = np.asarray(dist_mm, float) / 1000.0
    ok = dist > 0
    assert ok.mean() > 0.95
    expected = ROOM.distance(ROOM.theta - np.deg2rad(angle[ok]))
    err = np.abs(dist[ok] - expected)
    assert np.median(err) < 0.015 and np.percentile(err, 95) < 0.04


def check_scan(scan) -> None:
    check_points(np.rad2deg(-scan.angle), scan.range * 1000.0)


@pytest.mark.parametrize("endpoint", ["pty", "rfc2217"])
def test_our_driver_in_real_time(served, endpoint):
    dev, endpoints = served
    levels = []
    set_dtr = dev.set_dtr
    dev.set_dtr = lambda level, t: (levels.append(level), set_dtr(level, t))
    with RPLidar(endpoints[endpoint]) as lidar:
        assert lidar.info().model == 0x28
        assert lidar.typical_mode().name == "Sensitivity"
        lidar.start_scan("Sensitivity" if endpoint == "pty" else "Standard")
        scans = list(lidar.iter_scans(3))
        if endpoint == "rfc2217":
            assert dev.dtr is False  # cleared on open, carried in-band
    assert all(s.rejected_bytes == 0 for s in scans)
    check_scan(scans[-1])
    # rotation from the device side (points per turn), immune to host scheduling jitter
    per_rev = 787 if endpoint == "pty" else 197
    assert len(scans[-1].t) == pytest.approx(per_rev, rel=0.05)
    if endpoint == "rfc2217":
        deadline = time.monotonic() + 1.0
        while levels[-2:] != [True, False] and time.monotonic() < deadline:
            time.sleep(0.01)
        # stop_motor asserted DTR through RFC 2217; the client's leaving released it
        assert levels[-2:] == [True, False] and dev.dtr is False


@pytest.mark.parametrize("endpoint", ["pty", "rfc2217"])
def test_wrong_baud_is_garbage(served, endpoint):
    _, endpoints = served
    lidar = RPLidar(endpoints[endpoint], baudrate=57600, timeout=0.5)
    try:
        with pytest.raises(DeviceTimeout, match="57600"):
            lidar.info()
    finally:
        lidar.port.close()


def test_rplidar_package(served, url_serial):
    import rplidar

    _, endpoints = served
    lidar = rplidar.RPLidar(endpoints["rfc2217"])
    try:
        info = lidar.get_info()
        assert info["model"] == 0x28 and info["firmware"] == (1, 28) and info["hardware"] == 7
        assert info["serialnumber"] == "A7D29BC1E8839EF2C0E69EF736601D05"
        assert lidar.get_health() == ("Good", 0)
        scans = []
        for scan in lidar.iter_scans():
            scans.append(scan)
            if len(scans) == 3:
                break
    finally:
        lidar.stop()
        lidar.stop_motor()
        lidar.disconnect()
    _, angle, dist = zip(*scans[-1], strict=True)
    assert len(angle) == pytest.approx(197, rel=0.05)
    check_points(angle, dist)


def test_pyrplidar_package(served, url_serial, capsys):
    from pyrplidar import PyRPlidar

    _, endpoints = served
    lidar = PyRPlidar()
    lidar.connect(port=endpoints["rfc2217"], baudrate=115200, timeout=3)
    try:
        info = lidar.get_info()
        assert (info.model, info.firmware_major, info.firmware_minor) == (0x28, 1, 28)
        health = lidar.get_health()
        assert (health.status, health.error_code) == (0, 0)
        rate = lidar.get_samplerate()
        assert (rate.t_standard, rate.t_express) == (508, 254)
        modes = lidar.get_scan_modes()
        assert [m.name for m in modes] == [
            "Standard",
            "Express",
            "Boost",
            "Sensitivity",
            "Stability",
        ]
        assert [m.ans_type for m in modes] == [0x81, 0x82, 0x84, 0x84, 0x84]
        assert [m.us_per_sample / 256 for m in modes] == [508, 254, 127, 127, 201]
        assert lidar.get_scan_mode_typical() == 3
        lidar.set_motor_pwm(660)
        for mode, per_rev in ((3, 787), (0, 394)):  # ultra capsules, then legacy express
            revs = _revolutions(lidar.start_scan_express(mode)(), 3)
            lidar.stop()
            time.sleep(0.05)
            lidar.lidar_serial._serial.reset_input_buffer()  # pyrplidar never drains after STOP
            angle, dist = zip(*revs[-1], strict=True)
            assert len(angle) == pytest.approx(per_rev, rel=0.03)
            check_points(angle, dist)
    finally:
        lidar.stop()
        lidar.set_motor_pwm(0)
        lidar.disconnect()
    capsys.readouterr()


def _revolutions(measurements, count):
    revs, current, started = [], [], False
    for m in measurements:
        if m.start_flag:
            if started:
                revs.append(current)
                if len(revs) == count:
                    return revs
            current, started = [], True
        current.append((m.angle, m.distance))
    raise AssertionError("stream ended")


def _cli(*args, timeout=30):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [sys.executable, "-m", "dcl_hil", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_cli_serve_and_query(tmp_path):
    ports = tmp_path / "ports.json"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dcl_hil",
            "serve",
            "lidar",
            "--room",
            "5x4",
            "--pose",
            "2,1.5,0.5",
            "--ports-file",
            str(ports),
            "--duration",
            "20",
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 15
        while not ports.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        endpoints = json.loads(ports.read_text())["lidar"]
        assert endpoints["rfc2217"].startswith("rfc2217://127.0.0.1:")
        info = _cli("lidar", "info", "--ports-file", str(ports), "--json")
        assert info.returncode == 0, info.stderr
        assert json.loads(info.stdout)["model"] == "0x28"
        scan = _cli("lidar", "scan", "--port", endpoints["pty"], "--scans", "2", "--json")
        assert scan.returncode == 0, scan.stderr
        rows = [json.loads(line) for line in scan.stdout.splitlines()]
        assert len(rows) == 2 and all(r["points"] > 700 for r in rows)
        assert all(1.4 < r["range_min_m"] < r["range_max_m"] < 3.95 for r in rows)  # 1.5 … 3.9 m
    finally:
        server.terminate()
        server.wait(5)
    assert server.returncode == 0


def test_cli_missing_ports_file_is_a_config_error(tmp_path):
    result = _cli("lidar", "info", "--ports-file", str(tmp_path / "none.json"), "--wait", "0.1")
    assert result.returncode == 2 and "--ports-file" in result.stderr


def test_cli_bad_config_is_one_line_exit_2():
    result = _cli("serve", "lidar", "--room", "6by4")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "dcl-hil: error: --room: expected WxH in metres like 6x4, got '6by4'"
    ]
