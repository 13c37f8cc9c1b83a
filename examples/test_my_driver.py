"""Testing a driver against emulated devices, the way your own test suite would.

With dcl_hil installed (`pip install dcl_hil`), pytest loads its plugin by itself: the fixtures
`rplidar_a2`, `md49_board`, `can_encoder_node` and `serial_urls`, the markers that configure them,
and the `hil://` pyserial URL. Nothing here imports the emulator; the drivers are used unchanged.

    python -m pytest examples/test_my_driver.py

The "driver under test" is the third-party `rplidar` package, this project's own drivers and a
small scan loop standing in for an application (`scan_loop`).
"""

from __future__ import annotations

import itertools
import time

import pytest
import rplidar
import serial

from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar import RPLidar


def scan_loop(lidar: rplidar.RPLidar, count: int, each=None, limit_s: float = 10.0) -> list[float]:
    """Your application's loop: `count` scans, restarting the scan when the stream breaks (the
    package raises on a misaligned stream and never resynchronizes); the times they came.
    `each(n)` is called after the n-th scan."""
    stamps: list[float] = []
    end = time.monotonic() + limit_s
    while len(stamps) < count and time.monotonic() < end:
        try:
            for _ in lidar.iter_scans():
                stamps.append(time.monotonic())
                if each is not None:
                    each(len(stamps))
                if len(stamps) == count:
                    break
        except rplidar.RPLidarException:
            lidar.stop()
            lidar.clear_input()
    return stamps


@pytest.mark.rplidar_a2(room="8x5", seed=3)
def test_the_rplidar_package_keeps_scanning_through_a_stall(rplidar_a2, serial_urls):
    lidar = rplidar.RPLidar(rplidar_a2.rfc2217)  # `serial_urls`: its serial.Serial opens URLs

    def stall_after_five(n: int) -> None:
        if n == 5:
            rplidar_a2.inject("stall", duration=0.8)  # the adapter hangs for 0.8 s

    try:
        stamps = scan_loop(lidar, 12, each=stall_after_five)
    finally:
        lidar.stop()
        lidar.stop_motor()
        lidar.disconnect()
    assert len(stamps) == 12
    assert max(b - a for a, b in itertools.pairwise(stamps)) > 0.7  # it did notice
    assert [e["phase"] for e in rplidar_a2.fault_log] == ["start", "end"]


def test_the_rplidar_package_on_hil(serial_urls, tmp_path):
    faults = tmp_path / "faults.yaml"
    faults.write_text("- {at: 2.0, duration: 0.5, device: lidar, kind: stall}\n")
    lidar = rplidar.RPLidar(f"hil://rplidar-a2?room=6x4&seed=1&faults={faults}")  # no pty at all
    try:
        assert lidar.get_info()["model"] == 0x28
        stamps = scan_loop(lidar, 15)
    finally:
        lidar.stop()
        lidar.stop_motor()
        lidar.disconnect()
    assert len(stamps) == 15


@pytest.mark.parametrize(
    ("rplidar_a2", "firmware"),
    [({"profile": "a2m8"}, (1, 28)), ({"profile": "a2m8-legacy"}, (1, 20))],
    indirect=["rplidar_a2"],
)
def test_our_driver_reads_each_firmware(rplidar_a2, firmware):
    with RPLidar(rplidar_a2.rfc2217) as lidar:
        info = lidar.info()
        assert (info.firmware_major, info.firmware_minor) == firmware
        lidar.start_scan()  # the typical mode of that firmware
        scan = next(lidar.iter_scans(2))
    assert scan.rejected_bytes == 0 and len(scan.t) > 100


@pytest.mark.md49_board(speed=(0.2, 0.3))
def test_the_md49_driver_reads_what_the_wheels_turned(md49_board):
    with MD49(md49_board.pty, timeout=0.2) as md49:
        first = md49.read_encoders()
        time.sleep(0.5)
        second = md49.read_encoders()
    left, right = second.left - first.left, second.right - first.right
    assert right / left == pytest.approx(1.5, rel=0.1)  # the wheels' true ratio
    assert md49_board.counts()[0] >= second.left  # the board's register, a moment later


def test_the_md49_driver_on_hil():
    port = serial.serial_for_url("hil://md49?speed=0.2,0.3", baudrate=38400, timeout=0.05)
    with MD49(port) as md49:
        assert md49.volts() == 24
        md49.set_mode(1)
        md49.set_speeds(20, 20)  # the host takes over the wheels
        time.sleep(0.5)
        assert md49.speeds() == (20, 20)
