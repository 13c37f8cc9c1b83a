"""Our RPLidar driver against the mock over the in-memory timed wire (lockstep)."""

from __future__ import annotations

import errno

import numpy as np
import pytest
from rplidar_support import ROOM, lockstep

from dcl_hil.drivers.rplidar import (
    DeviceHealthError,
    DeviceProtocolError,
    DeviceTimeout,
    LocalProtocolError,
    RPLidar,
    RplidarError,
)
from dcl_hil.drivers.rplidar import protocol as P
from firmware_mocks.faults import FaultySerial
from firmware_mocks.rplidar_a2 import A2M8_LEGACY, STALL_ERROR_CODE, RplidarA2


def room_error(scan) -> np.ndarray:
    v = scan.valid
    return scan.range[v] - ROOM.distance(ROOM.theta + scan.angle[v])


def make(**kw):
    dev = FaultySerial(RplidarA2(ROOM, **kw), "lidar")  # faults injected as a schedule would
    port = lockstep(dev)
    return dev, port, RPLidar(port)


def test_queries():
    _dev, _port, lidar = make()
    info = lidar.info()
    assert (info.model, info.firmware, info.hardware) == (0x28, (1, 28), 7)
    assert lidar.health() == P.Health(0, 0)
    assert lidar.sample_rate() == P.SampleRate(508, 254)
    assert lidar.acc_board_flags() & 1
    assert [m.name for m in lidar.scan_modes()] == [
        "Standard",
        "Express",
        "Boost",
        "Sensitivity",
        "Stability",
    ]
    assert lidar.typical_mode().name == "Sensitivity"
    assert lidar.scan_modes()[4].us_per_sample == 201.0


def test_health_code_through_driver_is_little_endian():
    dev, port, lidar = make()
    dev.inject("health", port.clock.now, status="warning", code=1)
    assert lidar.health() == P.Health(1, 1)


@pytest.mark.parametrize("mode", ["Standard", "express", 2, "Sensitivity", 4])
def test_scans_in_every_mode_match_the_room(mode):
    dev, port, lidar = make()
    chosen = lidar.start_scan(mode)
    scans = list(lidar.iter_scans(3))
    scan = scans[-1]
    per_rev = 1e6 / chosen.us_per_sample / 10.0
    assert len(scan.t) == pytest.approx(per_rev, rel=0.03)
    assert scan.frequency_hz == pytest.approx(10.0, rel=0.05)
    assert scan.mode == chosen.name
    err = room_error(scan)
    assert scan.valid.mean() > 0.99
    assert np.median(np.abs(err)) < 0.01 and np.percentile(np.abs(err), 99) < 0.04
    assert np.all(np.diff(scan.t) >= 0) and scan.stamp <= port.clock.now
    lidar.close()
    port.clock.advance(0.01)  # lockstep: the PWM 0 frame reaches the device as time passes
    assert dev.scanning is None and dev.pwm == 0


def test_express_request_always_carries_its_payload():
    dev, _port, lidar = make()
    lidar.start_scan("Boost")
    express = [r for r in dev.requests_seen if r.cmd == 0x82]
    assert [r.payload for r in express] == [bytes([2, 0, 0, 0, 0])]


def test_legacy_firmware_uses_working_mode_0_and_sample_rate():
    dev, _port, lidar = make(profile=A2M8_LEGACY)
    assert not lidar.conf_supported
    assert [m.name for m in lidar.scan_modes()] == ["Standard", "Express"]
    assert lidar.start_scan().name == "Express"
    assert [r.payload[0] for r in dev.requests_seen if r.cmd == 0x82] == [0]
    assert len(next(lidar.iter_scans(1)).t) > 300


def test_poll_never_advances_the_clock():
    _dev, port, lidar = make()
    lidar.start_scan("Sensitivity")
    now = port.clock.now
    for _ in range(50):
        assert lidar.poll() == []
    assert port.clock.now == now
    scans = []
    for _ in range(150):  # the simulation advances; the node polls after each step
        port.clock.advance(0.01)
        scans += lidar.poll()
    assert len(scans) >= 5
    assert all(s.stamp <= port.clock.now for s in scans)
    assert scans[-1].stamp > port.clock.now - 0.12


def test_unknown_mode_names_the_choices():
    _dev, _port, lidar = make()
    with pytest.raises(LocalProtocolError, match="Sensitivity"):
        lidar.start_scan("Turbo")


def test_protection_stop_raises_health_error_and_reset_recovers():
    dev, port, lidar = make()
    dev.inject("health", port.clock.now, duration=0.5, status="error", code=0x0042)
    with pytest.raises(DeviceHealthError, match="0x0042") as exc:
        lidar.start_scan()
    assert exc.value.error_code == 0x42
    port.clock.advance(0.5)  # the fault is over; Protection Stop lasts until RESET
    with pytest.raises(DeviceHealthError):
        lidar.start_scan()
    banner = lidar.reset()
    assert banner.startswith(b"RP LIDAR System.")
    lidar.start_scan()
    assert len(next(lidar.iter_scans(1)).t) > 700


def test_silent_device_times_out_with_a_hint():
    dev, _port, lidar = make(boot_time=10.0)
    dev.receive(P.encode_request(P.Command.RESET), 0.0)  # booting: deaf for 10 s
    lidar.timeout = 0.3
    with pytest.raises(DeviceTimeout, match="baud rate"):
        lidar.info()


def test_wrong_host_baud_gives_garbage_and_a_timeout():
    dev = RplidarA2(ROOM)
    lidar = RPLidar(lockstep(dev, host_baud=57600), timeout=0.3)
    with pytest.raises(DeviceTimeout):
        lidar.info()


def test_stalled_motor_times_out_the_scan_iterator_then_reset_recovers():
    dev, port, lidar = make()
    lidar.start_scan("Sensitivity")
    next(lidar.iter_scans(1))
    lidar.data_timeout = 0.5
    dev.inject("motor_stall", port.clock.now, duration=2.0)
    with pytest.raises(DeviceTimeout, match="motor"):
        list(lidar.iter_scans(100))
    assert lidar.health() == P.Health(2, STALL_ERROR_CODE)
    port.clock.advance(2.0)  # the jam clears
    lidar.reset()
    lidar.start_scan("Sensitivity")
    assert len(next(lidar.iter_scans(1)).t) > 700


def test_corrupted_stream_keeps_scanning_and_reports_rejections():
    dev, port, lidar = make(seed=5)
    lidar.start_scan("Sensitivity")
    dev.inject("corrupt", port.clock.now, rate=0.0003)
    scans = list(lidar.iter_scans(20))
    assert sum(s.rejected_bytes for s in scans) > 0
    assert sum(lidar.rejected.values()) > 0
    good = [s for s in scans[3:] if s.rejected_bytes == 0]  # the offset model has settled
    assert good and all(np.percentile(np.abs(room_error(s)), 99) < 0.04 for s in good)


def test_stop_drains_so_the_next_query_is_clean():
    _dev, _port, lidar = make()
    lidar.start_scan("Sensitivity")
    next(lidar.iter_scans(1))
    lidar.stop()
    before = dict(lidar.rejected)
    assert lidar.info().model == 0x28
    assert dict(lidar.rejected) == before


class NoModemLines:
    """A pty-like port: DTR ioctls fail with errno 25 (ENOTTY)."""

    def __init__(self, port):
        self._port = port

    def __getattr__(self, name):
        return getattr(self._port, name)

    def __setattr__(self, name, value):
        if name == "_port":
            object.__setattr__(self, name, value)
        elif name == "dtr":
            raise OSError(errno.ENOTTY, "Inappropriate ioctl for device")
        else:
            setattr(self._port, name, value)


def test_driver_tolerates_ports_without_modem_lines():
    dev = RplidarA2(ROOM)
    lidar = RPLidar(NoModemLines(lockstep(dev)))
    lidar.start_scan("Standard")
    assert len(next(lidar.iter_scans(1)).t) > 150
    lidar.close()


def test_dtr_reaches_the_mock():
    dev, port, lidar = make()
    assert dev.dtr is False  # cleared on open
    lidar.start_scan("Standard")
    lidar.close()
    port.clock.advance(0.01)
    assert dev.dtr is True  # stop_motor asserts DTR (A1 semantics)


def test_loop_url_is_accepted_and_times_out():
    lidar = RPLidar("loop://", timeout=0.1)
    with pytest.raises(DeviceTimeout, match="loop://"):
        lidar.info()
    lidar.close()


def test_bad_url_is_a_typed_error():
    with pytest.raises(RplidarError, match="nosuch"):
        RPLidar("nosuch://x")


def test_non_blocking_start_for_a_lockstep_node():
    _dev, port, lidar = make()
    mode = lidar.scan_modes()[3]
    now = port.clock.now
    lidar.start_scan(mode, check_health=False, wait=False)
    assert port.clock.now == now
    scans = []
    while len(scans) < 3:
        port.clock.advance(1 / 240)
        scans += lidar.poll()
    assert scans[-1].mode == "Sensitivity" and len(scans[-1].t) > 750


def test_wrong_descriptor_type_is_a_protocol_error():
    _dev, _port, lidar = make()
    boost = lidar.scan_modes()[2]
    bogus = P.ScanMode(2, "Boost", 127.0, 16.0, P.AnswerType.CAPSULED)  # device sends 0x84
    with pytest.raises(DeviceProtocolError, match="0x84"):
        lidar.start_scan(bogus)
    assert lidar.start_scan(boost).name == "Boost"
