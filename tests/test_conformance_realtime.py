"""`dcl-hil conformance` against the emulated devices served in real time on OS endpoints (a pty,
RFC 2217 on 127.0.0.1, an SLCAN pty), with the project's serving code (`SerialEndpoint`,
`RealtimeLoop`, `SlcanAdapter`).

Every device and profile passes; two broken devices (a lidar that ignores STOP over RFC 2217, an
MD49 that never times out at 9600 baud) fail exactly their check over real endpoints, which also
shows every other check passing there; a silent device fails everything, saying what to check,
in bounded time. The runs are wall-clock bound, not CPU bound, so a module fixture runs them
two at a time, each in its own process (served device and checker together): in one process
they would starve each other of the GIL and blur the timings they measure.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import threading
import time
import xml.etree.ElementTree as ET
from concurrent.futures import ProcessPoolExecutor

import pytest
from conformance_mutants import IgnoresStop

from dcl_hil import cli
from dcl_hil.conformance import check_lidar, check_md49
from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint
from firmware_mocks.analytic_sources import AnalyticWheels, RectangularRoom
from firmware_mocks.can_encoder_node import CanEncoderNode
from firmware_mocks.md49 import MD49Board
from firmware_mocks.rplidar_a2 import A2M8_LEGACY, RplidarA2
from firmware_mocks.slcan_adapter import SlcanAdapter

pytestmark = pytest.mark.realtime
ROOM = RectangularRoom(6.0, 4.0, (2.5, 1.5, 0.3))


class Silent:
    """A port with nothing behind it (power off, wrong cable)."""

    baudrate = 115200

    def receive(self, data: bytes, t: float) -> None:
        pass

    def transmit(self, t: float) -> list:
        return []

    def set_dtr(self, level: bool, t: float) -> None:
        pass


def served(device, run, period=0.001):
    """Serve `device` on a pty and RFC 2217 while `run(endpoints)` runs; its result and time."""
    endpoint = SerialEndpoint(device)
    loop = RealtimeLoop(period)
    loop.add(endpoint.service)
    thread = threading.Thread(target=loop.run, args=(120.0,), daemon=True)
    thread.start()
    start = time.monotonic()
    try:
        return run(endpoint.endpoints), time.monotonic() - start
    finally:
        loop.stop()
        thread.join(2.0)
        endpoint.close()


def can_cli(tmp):
    """`dcl-hil conformance can --can slcan:PTY --json --junit` against a served node."""
    node, adapter = CanEncoderNode(AnalyticWheels.from_rim_speeds(0.2, 0.3)), SlcanAdapter()
    loop = RealtimeLoop(0.0005)

    def serve(now):
        adapter.service(now)
        for msg in node.transmit(now):
            adapter.deliver(msg)

    loop.add(serve)
    thread = threading.Thread(target=loop.run, args=(60.0,), daemon=True)
    thread.start()
    out = {"json": tmp / "can.json", "junit": tmp / "can.xml"}
    try:
        args = ["conformance", "can", "--can", f"slcan:{adapter.path}"]
        code = cli.main([*args, "--json", str(out["json"]), "--junit", str(out["junit"])])
    finally:
        loop.stop()
        thread.join(2.0)
        adapter.close()
    return code, out


def silent_runs(endpoints):
    return check_lidar(endpoints["pty"]), check_md49(endpoints["rfc2217"])


def a2m8_pty(tmp):
    return served(RplidarA2(ROOM), lambda e: check_lidar(e["pty"]))


def md49_pty(tmp):
    return served(MD49Board(), lambda e: check_md49(e["pty"], quick=True), period=0.0005)


def silent(tmp):
    return served(Silent(), silent_runs)


def ignores_stop_rfc2217(tmp):
    return served(IgnoresStop(ROOM), lambda e: check_lidar(e["rfc2217"], quick=True))


def legacy_rfc2217(tmp):
    device = RplidarA2(ROOM, profile=A2M8_LEGACY)
    return served(device, lambda e: check_lidar(e["rfc2217"]))


def md49_never_times_out_rfc2217(tmp):
    board = MD49Board(baudrate=9600, serial_timeout=math.inf)
    return served(board, lambda e: check_md49(e["rfc2217"], baudrate=9600), period=0.0005)


JOBS = {  # a lidar job beside a lighter one, longest first: two workers finish together
    "a2m8 pty": a2m8_pty,
    "md49 9600 never times out rfc2217": md49_never_times_out_rfc2217,
    "a2m8 legacy rfc2217": legacy_rfc2217,
    "md49 pty": md49_pty,
    "ignores stop rfc2217": ignores_stop_rfc2217,
    "can slcan cli": can_cli,
    "silent": silent,
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("conformance")
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork")) as pool:
        futures = {name: pool.submit(job, tmp) for name, job in JOBS.items()}
        yield {name: f.result(timeout=180) for name, f in futures.items()}


def failed(report) -> dict[str, str]:
    return {c.name: c.detail for c in report.checks if not c.passed}


def test_a2m8_over_a_pty_passes_every_check(runs):
    report, _ = runs["a2m8 pty"]
    assert failed(report) == {}
    names = {c.name for c in report.checks}
    modes = ("standard", "express", "boost", "sensitivity", "stability")
    assert {f"lidar.scan.{m}" for m in modes} <= names
    assert {f"lidar.sample_rate.{m}" for m in modes} <= names
    assert report.device["model"] == "0x28 (A2M8)" and report.device["firmware"] == "1.28"


def test_a2m8_legacy_firmware_over_rfc2217_passes(runs):
    report, _ = runs["a2m8 legacy rfc2217"]
    assert failed(report) == {}
    assert {"lidar.scan.express", "lidar.scan.standard"} <= {c.name for c in report.checks}


def test_a_lidar_ignoring_stop_fails_only_the_stop_check_over_rfc2217(runs):
    report, _ = runs["ignores stop rfc2217"]
    problems = failed(report)
    assert set(problems) == {"lidar.stop"}, problems
    assert "the stream went on" in problems["lidar.stop"]


def test_md49_over_a_pty_passes_every_check(runs):
    report, _ = runs["md49 pty"]
    assert failed(report) == {}
    assert len(report.checks) == 26  # 13 GETs, 9 SETs, counting, watchdog, line rate, latency


def test_an_md49_that_never_times_out_fails_only_the_watchdog_at_9600_baud(runs):
    report, _ = runs["md49 9600 never times out rfc2217"]
    problems = failed(report)
    assert set(problems) == {"md49.timeout"}, problems
    assert "md49.timeout_disabled" in {c.name for c in report.checks}


def test_can_node_over_slcan_passes_and_the_cli_writes_json_and_junit(runs):
    code, out = runs["can slcan cli"]
    assert code == 0
    doc = json.loads(out["json"].read_text())
    assert doc["passed"] is True and doc["device"]["kind"] == "can"
    assert [c["name"] for c in doc["checks"]][:3] == [
        "can.wheel_ticks.frames",
        "can.wheel_ticks.period",
        "can.wheel_ticks.seq",
    ]
    assert all(
        set(c) == {"name", "passed", "measured", "expected", "detail"} for c in doc["checks"]
    )
    suite = ET.parse(out["junit"]).getroot().find("testsuite")  # noqa: S314 (our own file)
    assert suite.get("tests") == str(len(doc["checks"])) and suite.get("failures") == "0"


def test_a_silent_device_fails_every_check_saying_what_to_check_in_bounded_time(runs):
    (lidar, md49), elapsed = runs["silent"]
    assert elapsed < 10.0
    for report, hint in ((lidar, "baud rate"), (md49, "24 V supply")):
        assert report.checks and not any(c.passed for c in report.checks)
        assert all(hint in c.detail for c in report.checks)
