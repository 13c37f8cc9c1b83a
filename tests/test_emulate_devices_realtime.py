"""`dcl-hil emulate` with the real mocks in another process, read by our drivers on OS ports."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import can
import numpy as np
import pytest
import yaml

from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.scenario import SCENARIO_DIR
from tests.conftest import REPO

pytestmark = pytest.mark.realtime


def test_scan_and_encoder_periods_on_os_endpoints(tmp_path) -> None:
    data = yaml.safe_load((SCENARIO_DIR / "bench-static.yaml").read_text())
    data["robots"][1]["encoders"]["transport"] = "can"  # robot 2's counts over CAN
    scenario = tmp_path / "bench-can.yaml"
    scenario.write_text(yaml.safe_dump(data))
    ports_file = tmp_path / "ports.json"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dcl_hil",
            "emulate",
            str(scenario),
            "--duration",
            "20",
            "--ports-file",
            str(ports_file),
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        while not ports_file.exists():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no ports file"
            time.sleep(0.05)
        ports = json.loads(ports_file.read_text())
        assert ports["robot2"]["can"]["slcan"].startswith("/dev/pts/")
        assert "can" not in ports["robot1"]

        with RPLidar(ports["robot1"]["lidar"]["pty"]) as lidar:
            assert lidar.info().model == 0x28
            lidar.start_scan("Sensitivity")
            stamps = [scan.stamp for scan in lidar.iter_scans(max_scans=16)][4:]  # after spin-up
        assert np.mean(np.diff(stamps)) == pytest.approx(0.1, rel=0.05)

        with MD49(ports["robot1"]["md49"]["rfc2217"]) as md49:
            ticks = list(md49.samples(7))
        assert np.mean(np.diff([t.stamp for t in ticks])) == pytest.approx(1 / 6, rel=0.05)

        bus = can.Bus(
            interface="slcan",
            channel=ports["robot2"]["can"]["slcan"],
            bitrate=500000,
            sleep_after_open=0,
        )
        try:
            reader = CanWheelEncoder(bus)
            frames = [reader.read(2.0) for _ in range(7)]
        finally:
            bus.shutdown()
        assert np.mean(np.diff([f.stamp for f in frames])) == pytest.approx(1 / 6, rel=0.05)
    finally:
        proc.terminate()
        proc.wait(10)
