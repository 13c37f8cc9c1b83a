"""Regression tests for the served endpoints: each client below killed or stalled the server (or
hurt the next client) before; now the server keeps serving, and counts what was wrong."""

from __future__ import annotations

import collections
import contextlib
import itertools
import os
import random
import socket
import subprocess
import sys
import threading
import time

import pytest
import serial
from rplidar_support import ROOM
from serve_abuse import MALFORMED, REPO

from dcl_hil.drivers.rplidar import RPLidar
from dcl_hil.emulator import rfc2217_session
from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.md49 import MD49Board
from firmware_mocks.rplidar_a2 import RplidarA2
from firmware_mocks.slcan_adapter import SlcanAdapter

pytestmark = pytest.mark.realtime
GET_HEALTH = b"\xa5\x52"
HEALTH_REPLY = b"\xa5\x5a\x03\x00\x00\x00\x06\x00\x00\x00"
GET_ENCODERS = b"\x00\x25"


class Served:
    """An endpoint serviced in a thread; `errors` holds what would have killed the server."""

    def __init__(self, device) -> None:
        self.device = device
        self.endpoint = SerialEndpoint(device)
        self.addr = ("127.0.0.1", int(self.endpoint.endpoints["rfc2217"].rsplit(":", 1)[1]))
        self.loop = RealtimeLoop(0.001)
        self.loop.add(self.endpoint.service)
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.loop.run(60.0)
        except BaseException as exc:
            self.errors.append(exc)

    def alive(self) -> bool:
        return self.thread.is_alive() and not self.errors

    def settle(self, seconds: float = 0.1) -> None:
        time.sleep(seconds)
        assert self.alive(), self.errors

    def close(self) -> None:
        self.loop.stop()
        self.thread.join(5)
        self.endpoint.close()


@pytest.fixture(params=["lidar", "md49"])
def served(request):
    if request.param == "lidar":
        dev, ask, answer = RplidarA2(ROOM), GET_HEALTH, HEALTH_REPLY
    else:
        dev, ask, answer = MD49Board(AnalyticWheels.from_rim_speeds(0, 0)), GET_ENCODERS, bytes(8)
    srv = Served(dev)
    srv.ask, srv.answer = ask, answer
    yield srv
    srv.close()


def answers(srv: Served, kind: str) -> None:
    """A well-behaved client of `kind` (pty or rfc2217) gets the right reply."""
    with serial.serial_for_url(srv.endpoint.endpoints[kind], baudrate=srv.device.baudrate) as p:
        p.timeout = 2
        p.write(srv.ask)
        assert p.read(len(srv.answer)) == srv.answer


def test_port_probe_and_busy_port_give_up(served):
    for _ in range(5):
        socket.create_connection(served.addr).close()  # a port probe
    with socket.create_connection(served.addr):
        served.settle()
        socket.create_connection(served.addr).close()  # waits for the busy port, gives up
        served.settle()
    served.settle()
    answers(served, "pty")
    answers(served, "rfc2217")
    assert served.endpoint.stats()["rfc2217_clients"] >= 7


@pytest.mark.parametrize("name,data", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_telnet_is_ignored_and_counted(served, name, data):
    with socket.create_connection(served.addr) as s:
        s.sendall(data)
        served.settle()
    served.settle()
    assert served.endpoint.stats()["telnet_malformed"] == 1
    answers(served, "rfc2217")
    answers(served, "pty")


def test_random_bytes_over_tcp(served):
    rng = random.Random(10)
    for _ in range(10):
        with socket.create_connection(served.addr) as s:
            s.sendall(rng.randbytes(65536))
        served.settle(0.05)
    served.settle(0.3)


def test_rfc2217_client_leaving_releases_dtr_for_the_pty():
    srv = Served(RplidarA2(ROOM))
    try:
        url = srv.endpoint.endpoints["rfc2217"]
        serial.serial_for_url(url, baudrate=115200).close()  # pyserial opens with DTR asserted
        srv.settle(0.2)
        assert srv.device.dtr is False
        assert srv.endpoint.stats()["lines_released"] == 1
        with RPLidar(srv.endpoint.endpoints["pty"]) as lidar:
            lidar.start_scan("Standard")
            assert len(next(iter(lidar.iter_scans(1))).t) > 150
    finally:
        srv.close()


def test_request_flood_does_not_stall_the_server():
    """64 KiB of GET_INFO at once took the loop 0.4 s per 4 KiB read: every client stalled."""
    srv = Served(RplidarA2(ROOM))
    ticks: list[float] = []
    srv.loop.add(lambda _now: ticks.append(time.monotonic()))
    try:
        with socket.create_connection(srv.addr) as flood:
            flood.setblocking(False)
            with contextlib.suppress(BlockingIOError):
                flood.send(b"\xa5\x50" * 32768)  # GET_INFO as fast as TCP takes it, never read
            start = len(ticks)
            time.sleep(1.0)
            gaps = [b - a for a, b in itertools.pairwise(ticks[start:])]
        assert max(gaps) < 0.15, max(gaps)
        srv.settle()
        assert srv.endpoint.stats()["line_overrun_bytes"] > 0  # replies beyond the line's rate
    finally:
        srv.close()


def test_a_client_that_never_reads_has_a_bounded_buffer():
    with socket.create_server(("127.0.0.1", 0)) as listener:
        theirs = socket.create_connection(listener.getsockname())
        theirs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        mine, _ = listener.accept()
    mine.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    stats = collections.Counter()
    session = rfc2217_session.Rfc2217Session(mine, 115200, lambda _level: None, stats, 0.0)
    try:
        for _ in range(256):
            session.send_data(b"\xff" * 4096)  # escaped to 8 KiB each, never read by `theirs`
            session.flush()
        assert len(session._out) <= rfc2217_session.OUT_CAP + 8192
        assert stats["rfc2217_unsent_bytes"] > 0
    finally:
        session.close()
        theirs.close()


@pytest.mark.parametrize("duration", ["-1", "0"])
def test_serve_encoders_rejects_a_duration_that_is_not_positive(duration):
    proc = subprocess.run(
        [sys.executable, "-m", "dcl_hil", "serve", "encoders", f"--duration={duration}"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [
        f"dcl-hil: error: --duration: must be > 0 s, got {float(duration)!r}"
    ]


def test_slcan_line_without_end_is_not_buffered():
    with SlcanAdapter() as adapter:
        fd = os.open(adapter.path, os.O_RDWR | os.O_NOCTTY)
        try:
            os.write(fd, b"x" * 3000)
            for _ in range(5):
                adapter.service(0.0)
            os.write(fd, b"\rV\r")
            adapter.service(0.0)
            assert os.read(fd, 64) == b"\aV1013\r"
        finally:
            os.close(fd)
        assert adapter.stats()["overlong_lines"] == 1


@pytest.mark.parametrize(
    ("entry", "served", "message"),
    [
        (
            "{at: 1, device: lidar, kind: stall}",
            "--can",
            "f.yaml[0].device: lidar is not served here",
        ),
        ("{at: 1, device: md49, kind: no_reply}", "--can", "f.yaml[0].device: md49 is not served"),
        ("{at: 1, device: can, kind: drop, robot: r1}", "--can", "f.yaml[0].robot: only `dcl-hil"),
        (
            "{at: 1, device: can, kind: late, delay: -1}",
            "--can",
            "f.yaml[0].delay: -1 must be >= 0",
        ),
        (
            "{at: 1, device: md49, kind: short_reply, keep: 9}",
            "--md49",
            "f.yaml[0].keep: 9 must be",
        ),
    ],
)
def test_serve_encoders_refuses_a_bad_fault_schedule_in_one_line(tmp_path, entry, served, message):
    (tmp_path / "f.yaml").write_text(f"- {entry}\n")
    command = ["serve", "encoders", served, "--faults", "f.yaml", "--duration", "1"]
    proc = subprocess.run(
        [sys.executable, "-m", "dcl_hil", *command, "--ports-file", "ports.json"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert proc.returncode == 2 and proc.stdout == ""
    [line] = proc.stderr.strip().splitlines()
    assert line.startswith(f"dcl-hil: error: {message}")
    assert not (tmp_path / "ports.json").exists()  # nothing was served
