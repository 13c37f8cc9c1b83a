"""`dcl-hil emulate` in real time: every device on OS endpoints, paced to the wall clock."""

from __future__ import annotations

import io
import json
import struct
import threading
import time

import numpy as np
import pytest
import serial

from dcl_hil.emulator.realtime import emulate
from dcl_hil.scenario import load_scenario
from tests.emulator_fakes import FakeLidar, fake_devices

pytestmark = pytest.mark.realtime


def test_emulate_serves_every_device_paced_to_the_wall_clock(tmp_path) -> None:
    ports_file = tmp_path / "ports.json"
    ready = threading.Event()
    out = io.StringIO()
    worker = threading.Thread(
        target=emulate,
        args=(load_scenario("paper-experiment"),),
        kwargs=dict(
            duration=4.0,
            ports_file=str(ports_file),
            devices=fake_devices,
            out=out,
            on_ready=lambda bench: ready.set(),
        ),
        daemon=True,
    )
    worker.start()
    assert ready.wait(20)
    ports = json.loads(ports_file.read_text())
    assert set(ports) == {"robot1", "robot2"}
    assert set(ports["robot1"]) == {"lidar", "md49"} and set(ports["robot2"]) == {"md49"}
    for devices in ports.values():
        for urls in devices.values():
            assert urls["pty"].startswith("/dev/pts/") and urls["rfc2217"].startswith("rfc2217://")

    lidar = serial.serial_for_url(ports["robot1"]["lidar"]["rfc2217"], baudrate=115200, timeout=0.2)
    md49 = serial.Serial(ports["robot2"]["md49"]["pty"], 38400, timeout=0.2)
    try:
        lidar.read(4096)  # settle: drop what arrived while connecting
        t0 = time.monotonic()
        received = 0
        polls = []
        next_poll = t0
        while time.monotonic() - t0 < 1.5:
            received += len(lidar.read(lidar.in_waiting or 1))
            if time.monotonic() >= next_poll:  # a host polling the encoders at 6 Hz
                md49.reset_input_buffer()
                md49.write(b"\x00\x25")
                reply = md49.read(8)
                assert len(reply) == 8
                polls.append((time.monotonic(), *struct.unpack(">ii", reply)))
                next_poll += 1 / 6
        elapsed = time.monotonic() - t0
    finally:
        lidar.close()
        md49.close()
    worker.join(10)
    assert not worker.is_alive()
    # the lidar stream arrives at its sample rate (4 bytes per sample), never above the line rate
    rate = received / 4 / elapsed
    assert rate == pytest.approx(FakeLidar.rate, rel=0.15)
    assert received / elapsed <= 11520 * 1.05
    # encoder replies answer at the polling period and the robot moves under the autopilot
    rows = np.array(polls)
    assert np.median(np.diff(rows[:, 0])) == pytest.approx(1 / 6, rel=0.1)
    assert rows[-1, 1] > rows[0, 1] and rows[-1, 2] > rows[0, 2]
    assert "robot1/lidar: pty /dev/pts/" in out.getvalue()
    assert "robot2 (" in out.getvalue()  # the status line
