"""This project's `RPLidar` driver through the faults a host has to survive: the device unplugged
(and back after a second) and a lidar left streaming by a host that died without STOP.

    python -m pytest examples/test_lidar_recovery.py

The application loop (`scans_reconnecting`) is what is under test: it reopens the port, by the
stable link path, whenever the driver or the port fails.
"""

from __future__ import annotations

import time

import pytest
import serial

from dcl_hil.drivers.rplidar import RPLidar, RplidarError
from dcl_hil.testing import emulated_rplidar


def scans_reconnecting(path: str, count: int, limit_s: float = 15.0) -> tuple[list, int]:
    """`count` scans from the lidar at `path`, reopening it whenever it fails; (scans, reopens)."""
    scans: list = []
    reconnects = 0
    end = time.monotonic() + limit_s
    while len(scans) < count and time.monotonic() < end:
        try:
            with RPLidar(path, timeout=0.5, data_timeout=1.0) as lidar:
                lidar.start_scan()
                for scan in lidar.iter_scans():
                    scans.append(scan)
                    if len(scans) == count:
                        break
        except (RplidarError, serial.SerialException, OSError):
            reconnects += 1
            time.sleep(0.2)
    return scans, reconnects


def test_our_driver_comes_back_after_an_unplug(tmp_path):
    unplug = [{"at": 3.0, "duration": 1.0, "kind": "unplug"}]
    with emulated_rplidar(faults=unplug, link=tmp_path / "ttyLIDAR") as lidar:
        scans, reconnects = scans_reconnecting(lidar.link, 40)
        back = lidar.now()
        log = lidar.fault_log
    assert len(scans) == 40 and reconnects >= 1
    assert [(e["t"], e["phase"]) for e in log] == [(3.0, "start"), (4.0, "end")]
    assert back > 4.5  # the last scans came after the device was back
    assert all(s.rejected_bytes == 0 for s in scans[-5:])


@pytest.mark.rplidar_a2(faults=[{"at": 0.0, "kind": "keep_streaming"}])
def test_our_driver_opens_a_lidar_left_streaming(rplidar_a2):
    crashed = RPLidar(rplidar_a2.rfc2217)
    crashed.start_scan()
    next(crashed.iter_scans())
    crashed.port.close()  # the host dies without STOP: the A2 keeps scanning
    with RPLidar(rplidar_a2.rfc2217) as lidar:
        assert lidar.info().model == 0x28  # answered despite the stale scan bytes first
        scans = list(lidar.iter_scans(3))
    assert len(scans) == 3
