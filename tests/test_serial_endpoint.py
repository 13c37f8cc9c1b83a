"""A SerialDevice served in real time on a pty and on RFC 2217, as real programs see it."""

from __future__ import annotations

import threading
import time

import pytest
import serial

from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint, write_ports_file

pytestmark = pytest.mark.realtime


class EchoDevice:
    """Answers every byte with byte+1; records DTR changes; can stream a fixed payload."""

    def __init__(self, baudrate: int = 115200) -> None:
        self.baudrate = baudrate
        self.out: list[tuple[float, bytes]] = []
        self.dtr_log: list[bool] = []
        self.received = bytearray()

    def receive(self, data: bytes, t: float) -> None:
        self.received += data
        self.out.append((t, bytes((b + 1) & 0xFF for b in data)))

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        ready = [c for c in self.out if c[0] <= t]
        self.out = [c for c in self.out if c[0] > t]
        return ready

    def set_dtr(self, level: bool, t: float) -> None:
        self.dtr_log.append(level)


@pytest.fixture
def served():
    device = EchoDevice()
    endpoint = SerialEndpoint(device)
    loop = RealtimeLoop(period=0.0005)
    loop.add(endpoint.service)
    thread = threading.Thread(target=loop.run, kwargs={"duration": 30}, daemon=True)
    thread.start()
    yield device, endpoint
    loop.stop()
    thread.join(timeout=5)
    endpoint.close()


@pytest.mark.parametrize("kind", ["pty", "rfc2217"])
def test_round_trip(served, kind):
    _device, endpoint = served
    with serial.serial_for_url(endpoint.endpoints[kind], baudrate=115200, timeout=2) as port:
        port.write(b"\x00\x41\xfe")
        assert port.read(3) == b"\x01\x42\xff"


def test_output_is_paced_at_the_line_rate(served):
    _device, endpoint = served
    payload = bytes(range(256)) * 8  # 2048 bytes = 0.178 s at 115200 8N1
    with serial.serial_for_url(endpoint.endpoints["rfc2217"], baudrate=115200, timeout=3) as port:
        started = time.monotonic()
        port.write(payload)
        got = port.read(len(payload))
        elapsed = time.monotonic() - started
    assert got == bytes((b + 1) & 0xFF for b in payload)
    assert elapsed >= 0.9 * len(payload) * 10 / 115200


def test_rfc2217_carries_dtr_to_the_device(served):
    device, endpoint = served
    with serial.serial_for_url(endpoint.endpoints["rfc2217"], baudrate=115200, timeout=1) as port:
        port.dtr = False
        port.dtr = True
        port.write(b"x")
        assert port.read(1) == b"y"  # the round trip orders us after the DTR requests
        assert device.dtr_log[-2:] == [False, True]
    deadline = time.monotonic() + 2.0
    while len(device.dtr_log) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert device.dtr_log[-3:] == [False, True, False]  # released when the client went


@pytest.mark.parametrize("kind", ["pty", "rfc2217"])
def test_wrong_baud_reads_garbage(served, kind):
    device, endpoint = served
    with serial.serial_for_url(endpoint.endpoints[kind], baudrate=9600, timeout=0.5) as port:
        time.sleep(0.1)  # let the endpoint see the new line settings
        port.write(b"\xa5\x50\xa5\x52")
        assert port.read(4) != b"\xa6\x51\xa6\x53"
    assert bytes(device.received[-4:]) != b"\xa5\x50\xa5\x52"


def test_pty_reopen_after_client_closes(served):
    _device, endpoint = served
    for _ in range(2):
        with serial.Serial(endpoint.endpoints["pty"], 115200, timeout=2) as port:
            port.write(b"a")
            assert port.read(1) == b"b"


def test_ports_file_is_json(tmp_path):
    target = tmp_path / "ports.json"
    write_ports_file(target, {"lidar": {"pty": "/dev/pts/1"}})
    assert target.read_text().startswith("{")
    assert not (tmp_path / "ports.json.tmp").exists()
