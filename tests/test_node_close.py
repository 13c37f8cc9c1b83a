"""A node whose devices' connections died closes in one line per device, never a traceback."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from rplidar_support import ROOM

from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint
from dcl_hil.node_runtime import NodeRuntime, NodeSpec
from dcl_hil.scenario import load_scenario
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.md49 import MD49Board
from firmware_mocks.rplidar_a2 import RplidarA2

pytestmark = pytest.mark.realtime


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_close_over_dead_device_connections_reports_each_in_one_line(capsys):
    md49 = SerialEndpoint(MD49Board(AnalyticWheels.from_rim_speeds(0.0, 0.0)), rfc2217_port=0)
    lidar = SerialEndpoint(RplidarA2(ROOM), rfc2217_port=0)
    loop = RealtimeLoop(period=0.5e-3)
    loop.add(md49.service)
    loop.add(lidar.service)
    thread = threading.Thread(target=loop.run, kwargs={"duration": 30}, daemon=True)
    thread.start()
    spec = NodeSpec(
        load_scenario("paper-experiment"),
        robot=1,
        md49=md49.endpoints["rfc2217"],
        lidar=lidar.endpoints["rfc2217"],
        listen=[f"tcp/127.0.0.1:{_free_port()}"],
    )
    try:
        runtime = NodeRuntime(spec)
        runtime.start()
        for _ in range(20):
            runtime.step(runtime.clock())
            time.sleep(0.01)
    finally:
        loop.stop()
        thread.join(timeout=5)
        md49.close()  # the served devices go away under the node
        lidar.close()
    time.sleep(0.2)
    capsys.readouterr()
    runtime.close()  # before: pyserial's SerialException from RPLidar.close, with a traceback
    err = capsys.readouterr().err.splitlines()
    assert "lidar" in runtime.close_failures
    assert len(err) == len(runtime.close_failures)
    assert all(line.startswith("dcl-hil node: ") for line in err)
