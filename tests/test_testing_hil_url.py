"""`hil://` through `serial.serial_for_url`: pacing on the wall clock, garbled bytes at the wrong
baud rate, DTR, a port closed and reopened, bad URLs named, and unmodified drivers on it (ours, the
`rplidar` package, the MD49 driver)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

import dcl_hil.testing  # registers hil://
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.rplidar import DeviceTimeout, RPLidar
from dcl_hil.testing import hil_url, serial_accepts_urls
from dcl_hil.testing.devices import SerialChain, room_of
from firmware_mocks.faults.serial import FaultySerial

BYTE = 10 / 115200
GET_INFO = bytes([0xA5, 0x50])
INFO_REPLY = bytes.fromhex("a55a1400000004281c0107a7d29bc1e8839ef2c0e69ef736601d05")
SCAN = bytes([0xA5, 0x20])
PWM_660 = bytes([0xA5, 0xF0, 0x02, 0x94, 0x02, 0xC1])

pytestmark = pytest.mark.realtime


def open_url(url: str = "hil://rplidar-a2", **kw) -> serial.SerialBase:
    kw.setdefault("timeout", 1.0)
    kw.setdefault("baudrate", 115200)  # pyserial's default is 9600, which garbles an A2
    return serial.serial_for_url(url, **kw)


def test_import_registers_the_handler():
    assert "dcl_hil.testing.urlhandler" in serial.protocol_handler_packages
    assert dcl_hil.testing.register_url_handler() is None  # idempotent
    assert serial.protocol_handler_packages.count("dcl_hil.testing.urlhandler") == 1


def test_a_reply_is_not_readable_before_the_line_has_carried_it():
    with open_url(baudrate=115200) as port:
        port.dtr = False
        t0 = time.monotonic()
        port.write(GET_INFO)
        assert port.read(0) == b"" and port.in_waiting == 0
        reply = port.read(len(INFO_REPLY))
        took = time.monotonic() - t0
    assert reply == INFO_REPLY
    # request and reply on the line, plus the device's 2 ms turnaround
    assert took >= (len(GET_INFO) + len(INFO_REPLY)) * BYTE + 0.002


def test_a_stream_never_outruns_the_line():
    with open_url(timeout=0) as port:
        port.dtr = False
        port.write(PWM_660 + SCAN)
        t0 = time.monotonic()
        got = 0
        while time.monotonic() - t0 < 1.5:
            got += len(port.read(4096))
            assert got <= (time.monotonic() - t0) / BYTE + 1
            time.sleep(0.01)
    assert got > 5000  # it did stream (Standard: ≈ 9.8 kB/s once the motor is stable)


def test_a_host_at_the_wrong_baud_rate_gets_garbage_both_ways():
    # host → device: the request is garbled, so the device never answers it
    with pytest.raises(DeviceTimeout, match="57600"):
        RPLidar("hil://rplidar-a2", baudrate=57600, timeout=0.3).info()
    # device → host: a stream read at half the rate is not the stream
    with open_url() as port:
        port.dtr = False
        port.write(PWM_660 + SCAN)
        time.sleep(1.0)
        port.baudrate = 57600
        port.reset_input_buffer()
        time.sleep(0.1)
        port.reset_input_buffer()  # what was on the line when the rate changed
        t1 = port.device_time()
        time.sleep(0.3)
        garbled = port.read(port.in_waiting)
        t2 = port.device_time()
        sent = port.wire.data()
        sent_meanwhile = len(port.wire.data(t1 - 0.01, t2))
    assert len(garbled) > 100
    # about one byte read for two sent (a 57600 frame spans two at 115200), none of them right
    assert garbled[:16] not in sent and len(garbled) < 0.75 * sent_meanwhile


def test_dtr_reaches_the_device_and_drops_when_the_port_closes():
    port = open_url()
    assert port.device.dtr is True  # pyserial asserts DTR on open: an A2's motor stops
    port.dtr = False
    assert port.device.dtr is False
    port.dtr = True
    port.close()
    assert port.device.dtr is False


def test_a_device_left_scanning_is_still_scanning_when_the_port_is_reopened():
    port = open_url()
    port.dtr = False
    port.write(PWM_660 + SCAN)
    assert port.read(7) == bytes.fromhex("a55a0500004081")
    time.sleep(1.0)  # the motor is up to speed, the records flow
    port.close()  # no STOP, as a crashed host
    time.sleep(0.3)
    port.dtr = False  # (asserted on open, DTR stops an A2's motor)
    port.open()
    time.sleep(0.3)
    stale = port.read(port.in_waiting)
    port.close()
    assert len(stale) > 1000 and b"\xa5\x5a" not in stale[:7]  # records, not a descriptor


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("hil://rplidar-a3", "unknown device 'rplidar-a3'"),
        ("hil://rplidar-a2?rooms=6x4", "'rooms' is not a rplidar-a2 option"),
        ("hil://rplidar-a2?room=6x4&room=5x5", "'room' given twice"),
        ("hil://rplidar-a2?room=6by4", "--room: expected WxH"),
        ("hil://rplidar-a2?room=6x4&pose=9,1,0", "outside the 6.0x4.0 m room"),
        ("hil://rplidar-a2?profile=a3", "profile: 'a3' is not one of"),
        ("hil://rplidar-a2?seed=one", "seed: expected an integer"),
        ("hil://rplidar-a2/extra", "unexpected '/extra'"),
        ("hil://md49?speed=0.2", "--speed: expected L,R"),
        ("hil://md49?baud=19200", "9600 or 38400"),
        ("hil://md49?room=6x4", "'room' is not a md49 option"),
        ("hil://md49?faults=/nonexistent/faults.yaml", "faults"),
    ],
)
def test_a_bad_url_names_the_part_that_is_wrong(url, message):
    with pytest.raises(serial.SerialException, match=message.replace("?", r"\?")):
        open_url(url)


def test_a_bad_fault_schedule_names_the_entry(tmp_path):
    path = tmp_path / "faults.yaml"
    path.write_text("- {at: 1.0, device: lidar, kind: corrupt, rate: 1.5}\n")
    with pytest.raises(serial.SerialException, match=r"faults.yaml\[0\].rate"):
        open_url(f"hil://rplidar-a2?faults={path}")
    path.write_text("- {at: 1.0, device: md49, kind: no_reply}\n")
    with pytest.raises(serial.SerialException, match=r"\[0\].device: 'md49' is not served here"):
        open_url(f"hil://rplidar-a2?faults={path}")


def test_a_bad_baudrate_is_a_value_error_as_in_pyserial():
    with pytest.raises(ValueError, match="baud"):
        open_url(baudrate=-5)


def test_our_driver_reads_the_room_on_hil():
    room = room_of("8x5", (3.0, 2.0, 0.4))
    with RPLidar("hil://rplidar-a2?room=8x5&pose=3,2,0.4&seed=2") as lidar:
        assert lidar.info().model == 0x28
        lidar.start_scan("Sensitivity")
        scans = list(lidar.iter_scans(2))
    scan = scans[-1]
    assert scan.rejected_bytes == 0 and len(scan.t) == pytest.approx(787, rel=0.05)
    ok = scan.range > 0
    err = np.abs(scan.range[ok] - room.distance(room.theta + scan.angle[ok]))
    assert ok.mean() > 0.95 and np.median(err) < 0.015


def test_the_rplidar_package_gets_scans_again_after_a_stall(tmp_path):
    """A stall loses bytes mid-record: the package, which never resynchronizes, raises; stopping
    and restarting the scan (what an application on it must do) gets scans again."""
    import rplidar

    faults = tmp_path / "stall.yaml"
    faults.write_text("- {at: 2.0, duration: 0.5, device: lidar, kind: stall}\n")
    with serial_accepts_urls():
        lidar = rplidar.RPLidar(f"hil://rplidar-a2?faults={faults}")
    port = lidar._serial_port
    stamps: list[float] = []
    try:
        while len(stamps) < 40 and port.device_time() < 8.0:
            try:
                for _ in lidar.iter_scans():
                    stamps.append(port.device_time())
                    if len(stamps) == 40:
                        break
            except rplidar.RPLidarException:
                lidar.stop()
                lidar.clear_input()
    finally:
        lidar.stop()
        lidar.stop_motor()
        lidar.disconnect()
    assert len(stamps) == 40
    before = [t for t in stamps if t < 2.0]
    after = [t for t in stamps if t > 2.6]
    assert before and len(after) >= 10
    assert not port.wire.chunks(2.0 + 1e-6, 2.5 - 1e-6)  # the line was silent meanwhile
    assert [(e["kind"], e["phase"], e["t"]) for e in port.fault_log] == [
        ("stall", "start", 2.0),
        ("stall", "end", 2.5),
    ]


def test_the_md49_driver_counts_the_wheels_on_hil():
    port = open_url("hil://md49?speed=0.2,0.3", baudrate=38400, timeout=0.05)
    with MD49(port) as md49:
        assert md49.volts() == 24 and md49.version() == 1
        first = md49.read_encoders()
        time.sleep(0.5)
        second = md49.read_encoders()
        with port.lock:
            truth = port.device.counts(port.device_time())
    left, right = second.left - first.left, second.right - first.right
    assert right / left == pytest.approx(1.5, rel=0.05)
    # 0.2 m/s on a 0.125 m wheel is 0.51 rev/s, 980 counts per rev → ≈ 500 counts/s
    assert left == pytest.approx(500 * (second.stamp - first.stamp), rel=0.1)
    assert 0 <= truth[0] - second.left < 50  # the board's register, a few ms later


class _Plug:
    """A device with fault hooks, for the unplug path of the port (any serial mock works)."""

    baudrate = 115200

    def receive(self, data, t):
        pass

    def transmit(self, t):
        return [(t, b"x")]

    def set_dtr(self, level, t):
        pass

    def fault_started(self, fault, t):
        pass

    def fault_ended(self, fault, t):
        pass


def test_an_unplugged_device_breaks_the_port_until_it_is_back_and_reopened(monkeypatch):
    def build(device, options):
        chain = SerialChain.of(_Plug(), "lidar")
        assert isinstance(chain.faults, FaultySerial)
        line = hil_url.PacedLine(chain.wire)
        return chain, line, chain.faults.timeline.log

    monkeypatch.setattr(hil_url, "build", build)
    port = open_url(timeout=0.05)
    assert port.read(1) == b"x"
    port.inject("unplug", duration=0.3)
    with pytest.raises(serial.SerialException, match="unplugged"):
        port.read(1)
    port.close()
    with pytest.raises(serial.SerialException, match="unplugged"):
        port.open()
    time.sleep(0.35)
    port.open()
    port.reset_input_buffer()
    assert port.read(1) == b"x"
    assert [e["phase"] for e in port.fault_log] == ["start", "end"]
    port.close()


def test_writes_take_their_line_time_and_can_be_aborted():
    with open_url(timeout=0) as port:
        port.dtr = False
        t0 = time.monotonic()
        port.write(bytes(1000))  # zeros: no request among them
        assert port.out_waiting > 900
        port.flush()
        assert time.monotonic() - t0 >= 1000 * BYTE
        assert port.out_waiting == 0
        port.write(bytes(1000))
        port.reset_output_buffer()
        assert port.out_waiting == 0
        assert 0 < port.stats()["discarded_output_bytes"] <= 1000


def test_serial_accepts_urls_only_for_urls(tmp_path):
    import os

    master, slave = os.openpty()
    try:
        with serial_accepts_urls():
            native = serial.Serial(os.ttyname(slave), 115200, timeout=0)
            url = serial.Serial("hil://md49", 38400, timeout=0)
        assert type(native).__module__ == "serial.serialposix"
        assert isinstance(url, hil_url.Serial)
        native.close()
        url.close()
    finally:
        os.close(master)
        os.close(slave)
    assert serial.Serial is serial.serialposix.Serial  # restored
