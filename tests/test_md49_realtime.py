"""`dcl-hil serve encoders` in a subprocess: the MD49 over pty and RFC 2217, the CAN node over an
SLCAN pty read by an unmodified python-can `slcan` client in another process."""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import time

import cantools
import pytest

from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder.emg49 import Emg49Geometry, Odometer
from dcl_hil.drivers.encoder.md49 import MD49
from tests.conftest import REPO

pytestmark = pytest.mark.realtime

COUNTS_PER_M = 980 / (math.pi * 0.125)


def cli_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO)}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    ports = tmp_path_factory.mktemp("serve") / "ports.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dcl_hil",
            "serve",
            "encoders",
            "--ports-file",
            str(ports),
            "--duration",
            "20",
            "--speed",
            "0.2,0.3",
        ],
        cwd=REPO,
        env=cli_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 15
    while not ports.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"serve encoders did not start: {proc.communicate()[1].decode()}")
        time.sleep(0.05)
    yield json.loads(ports.read_text())
    proc.terminate()
    proc.wait(timeout=5)


def test_ports_file_lists_every_endpoint(served):
    assert served["md49"]["pty"].startswith("/dev/pts/")
    assert served["md49"]["rfc2217"].startswith("rfc2217://127.0.0.1:")
    assert served["can"]["slcan"].startswith("/dev/pts/")


def test_md49_over_the_pty_counts_the_wheels_at_the_served_speed(served):
    with MD49(served["md49"]["pty"], timeout=0.2) as md49:
        assert md49.volts() == 24
        samples = list(md49.samples(4))
    odo = Odometer(Emg49Geometry(track_width=0.34))
    results = [odo.update(s) for s in samples][1:]
    for o in results:
        assert o.v == pytest.approx(0.25, abs=0.02)
        assert o.w == pytest.approx(0.1 / 0.34, abs=0.1)


def test_md49_speed_commands_over_rfc2217_take_over_the_wheels(served):
    with MD49(served["md49"]["rfc2217"], timeout=0.2) as md49:
        md49.set_mode(1)
        md49.set_acceleration(10)
        md49.set_speeds(-64, -64)  # half reverse on both
        time.sleep(0.5)  # ramp: 64 units at 10 per 16 ms
        first = md49.read_encoders()
        time.sleep(0.5)
        md49.set_speeds(-64, -64)
        second = md49.read_encoders()
        md49.set_speeds(0, 0)
    rate = -122 / 60 * 980 * 64 / 127  # counts/s at output -64
    dt = second.device_time - first.device_time
    assert (second.left - first.left) / dt == pytest.approx(rate, rel=0.05)
    assert (second.right - first.right) / dt == pytest.approx(rate, rel=0.05)


def test_an_unmodified_python_can_slcan_client_reads_the_node(served):
    script = (
        "import can, json\n"
        f"bus = can.Bus(interface='slcan', channel={served['can']['slcan']!r}, bitrate=500000,"
        " sleep_after_open=0, ignore_config=True)\n"
        "out = []\n"
        "while len(out) < 8:\n"
        "    m = bus.recv(3.0)\n"
        "    assert m is not None, 'no frame'\n"
        "    out.append([m.arbitration_id, m.is_extended_id, bytes(m.data).hex()])\n"
        "bus.shutdown()\n"
        "print(json.dumps(out))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, timeout=20, cwd=REPO, env=cli_env()
    )
    assert done.returncode == 0, done.stderr.decode()
    frames = json.loads(done.stdout)
    db = cantools.database.load_file(str(can_codec.DBC_PATH))
    ticks = [db.decode_message(i, bytes.fromhex(d)) for i, ext, d in frames if i == 0x120]
    assert all(not ext for _, ext, _ in frames)
    assert len(ticks) >= 6
    seqs = [t["seq"] for t in ticks]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    per_frame = [b["right_count"] - a["right_count"] for a, b in itertools.pairwise(ticks)]
    # 0.3 m/s rim speed → ≈ 125 counts per 1/6 s (unless the MD49 test stopped the wheels)
    assert all(abs(d) <= 0.35 * COUNTS_PER_M / 6 for d in per_frame)


def test_dcl_hil_encoders_read_over_slcan(served):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "dcl_hil",
            "encoders",
            "read",
            "--can",
            f"slcan:{served['can']['slcan']}",
            "--samples",
            "3",
            "--json",
        ],
        capture_output=True,
        timeout=20,
        cwd=REPO,
        env=cli_env(),
    )
    assert done.returncode == 0, done.stderr.decode()
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(rows) == 3
    assert rows[0]["v"] is None and rows[1]["v"] is not None


def test_encoders_read_bad_can_spec_is_a_one_line_config_error():
    done = subprocess.run(
        [sys.executable, "-m", "dcl_hil", "encoders", "read", "--can", "can0"],
        capture_output=True,
        timeout=20,
        cwd=REPO,
        env=cli_env(),
    )
    assert done.returncode == 2
    assert done.stderr.decode().strip() == (
        "dcl-hil: error: --can: expected INTERFACE:CHANNEL (e.g. socketcan:can0), got 'can0'"
    )


def test_a_vanished_port_raises_a_typed_error_naming_it():
    import threading

    from dcl_hil.drivers.encoder.errors import EncoderError
    from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint
    from firmware_mocks.md49 import MD49Board

    endpoint = SerialEndpoint(MD49Board(), rfc2217_port=None)
    loop = RealtimeLoop(period=0.0005)
    loop.add(endpoint.service)
    thread = threading.Thread(target=loop.run, kwargs={"duration": 10}, daemon=True)
    thread.start()
    path = endpoint.endpoints["pty"]
    md49 = MD49(path, timeout=0.1, backoff=0.01, reopen_attempts=2)
    assert md49.read_encoders().counter_bits == 32
    loop.stop()
    thread.join(timeout=5)
    endpoint.close()  # the "USB cable" is pulled: the pty master goes away
    with pytest.raises(EncoderError, match=path):
        md49.read_encoders()
    md49.close()


def test_opening_a_missing_port_is_a_typed_error():
    from dcl_hil.drivers.encoder.errors import EncoderDisconnected

    with pytest.raises(EncoderDisconnected, match="/dev/ttyNOPE0"):
        MD49("/dev/ttyNOPE0")


def test_a_client_at_the_wrong_baud_gets_no_sample(served):
    from dcl_hil.drivers.encoder.errors import EncoderTimeout

    with (
        MD49(
            served["md49"]["rfc2217"], baudrate=9600, timeout=0.1, retries=0, reopen_attempts=0
        ) as md49,
        pytest.raises(EncoderTimeout, match="9600 baud"),
    ):
        md49.read_encoders()
