"""The A2M8 firmware mock in lockstep: replies, state machine, motor, pacing, faults."""

from __future__ import annotations

import numpy as np
import pytest
from rplidar_support import ROOM

from dcl_hil.drivers.rplidar import protocol as P
from dcl_hil.transport import TimedWire
from firmware_mocks.device import SerialDevice
from firmware_mocks.faults import FaultySerial
from firmware_mocks.rplidar_a2 import A2M8, A2M8_LEGACY, STALL_ERROR_CODE, STOPPED_HZ, RplidarA2


class Bench:
    """Drive a mock by hand: send requests at times, collect its UART output on a timed wire.
    The mock is seen through `FaultySerial`, so tests inject faults as a schedule would."""

    def __init__(self, **kw):
        self.dev = FaultySerial(RplidarA2(ROOM, **kw), "lidar")
        self.wire = TimedWire(115200)
        self.chunks: list[tuple[float, bytes]] = []
        self.t = 0.0

    def send(self, frame: bytes, t: float | None = None) -> None:
        self.run_to(self.t if t is None else t)
        self.dev.receive(frame, self.t)

    def run_to(self, t: float, step: float = 0.005) -> bytes:
        out = bytearray()
        while self.t < t - 1e-12:
            self.t = min(t, self.t + step)
            for ready, data in self.dev.transmit(self.t):
                assert ready <= self.t + 1e-12
                self.chunks.append((ready, data))
                self.wire.send(data, ready)
            out += self.wire.receive(self.t)
        return bytes(out)

    def ask(self, frame: bytes, wait: float = 0.05) -> bytes:
        self.send(frame)
        return self.run_to(self.t + wait)


def test_mock_is_a_serial_device():
    assert isinstance(RplidarA2(ROOM), SerialDevice)


@pytest.mark.parametrize(
    ("request_hex", "reply_hex"),
    [
        (
            "A5 50",
            "A5 5A 14 00 00 00 04 28 1C 01 07 A7 D2 9B C1 E8 83 9E F2 C0 E6 9E F7 36 60 1D 05",
        ),
        ("A5 52", "A5 5A 03 00 00 00 06 00 00 00"),
        ("A5 59", "A5 5A 04 00 00 00 15 FC 01 FE 00"),
        ("A5 FF 04 00 00 00 00 5E", "A5 5A 04 00 00 00 FF 01 00 00 00"),
        ("A5 84 04 70 00 00 00 55", "A5 5A 06 00 00 00 20 70 00 00 00 05 00"),
        ("A5 84 04 7C 00 00 00 59", "A5 5A 06 00 00 00 20 7C 00 00 00 03 00"),
        ("A5 84 06 71 00 00 00 03 00 55", "A5 5A 08 00 00 00 20 71 00 00 00 00 7F 00 00"),
        ("A5 84 06 74 00 00 00 03 00 50", "A5 5A 08 00 00 00 20 74 00 00 00 00 10 00 00"),
        ("A5 84 06 75 00 00 00 03 00 51", "A5 5A 05 00 00 00 20 75 00 00 00 84"),
        (
            "A5 84 06 7F 00 00 00 03 00 5B",
            "A5 5A 10 00 00 00 20 7F 00 00 00" + b"Sensitivity\0".hex(),
        ),
        ("A5 84 06 71 00 00 00 00 00 56", "A5 5A 08 00 00 00 20 71 00 00 00 00 FC 01 00"),
        ("A5 84 06 71 00 00 00 04 00 52", "A5 5A 08 00 00 00 20 71 00 00 00 00 C9 00 00"),
        ("A5 84 06 7F 00 00 00 00 00 58", "A5 5A 0D 00 00 00 20 7F 00 00 00" + b"Standard\0".hex()),
        ("A5 84 04 01 00 00 00 24", ""),  # CONF 0x01: silence by default ([OPEN])
        ("A5 84 06 71 00 00 00 09 00 5F", ""),  # unknown mode id
        ("A5 82 05 07 00 00 00 00 25", ""),  # unknown working mode: no descriptor
        ("A5 82", ""),  # bare EXPRESS_SCAN (Adafruit bug): incomplete request
        ("A5 33", ""),  # unknown command
    ],
)
def test_replies_are_byte_exact(request_hex, reply_hex):
    bench = Bench()
    assert bench.ask(bytes.fromhex(request_hex)) == bytes.fromhex(reply_hex)


def test_desired_rot_freq_reply_is_optional():
    bench = Bench(desired_rot_freq=(600, 660))
    got = bench.ask(P.encode_lidar_conf(P.ConfType.DESIRED_ROT_FREQ))
    assert got == bytes.fromhex("A5 5A 08 00 00 00 20 01 00 00 00 58 02 94 02")


def test_legacy_profile_has_no_conf_and_express_mode0():
    bench = Bench(profile=A2M8_LEGACY, initial_pwm=660)
    assert bench.ask(P.encode_lidar_conf(P.ConfType.SCAN_MODE_COUNT)) == b""
    assert bench.ask(P.encode_request(P.Command.GET_INFO))[7:10] == bytes([0x28, 20, 1])
    assert bench.ask(P.encode_express_scan(3)) == b""  # no ultra modes before fw 1.24
    got = bench.ask(P.encode_express_scan(0), wait=1.5)
    assert got[:7] == bytes.fromhex("A5 5A 54 00 00 40 82")
    assert (got[7] >> 4, got[8] >> 4) == (0xA, 0x5)


def decode(raw: bytes):
    dec = P.Decoder()
    return dec, dec.feed(raw, 0.0)


@pytest.mark.parametrize(
    ("frame", "atype", "us"),
    [
        (P.encode_request(P.Command.SCAN), 0x81, 508),
        (P.encode_express_scan(1), 0x82, 254),
        (P.encode_express_scan(2), 0x84, 127),
        (P.encode_express_scan(3), 0x84, 127),
        (P.encode_express_scan(4), 0x84, 201),
    ],
)
def test_every_mode_streams_at_its_sample_period_and_within_the_line_rate(frame, atype, us):
    bench = Bench(initial_pwm=660)
    bench.run_to(2.0)  # motor at speed
    raw = bench.ask(frame, wait=1.0)
    dec, events = decode(raw)
    assert events[0].data_type == atype
    nodes = sum(len(e) for e in events if isinstance(e, P.Nodes))
    assert nodes == pytest.approx(1.0 / (us * 1e-6), rel=0.05)
    assert dec.rejected_total == 0
    # pacing: bytes never faster than 10 bits/baud, and every record after its last sample
    ends = []
    line_free = 0.0
    for ready, data in bench.chunks:
        line_free = max(line_free, ready) + len(data) * 10 / 115200
        ends.append(line_free)
    assert bench.wire.bytes_sent / (ends[-1] - bench.chunks[0][0]) <= 11520 * 1.0001
    ready = np.array([r for r, _ in bench.chunks[1:]])
    assert np.all(np.diff(ready) > 0)
    per = 96 if atype == 0x84 else 32 if atype == 0x82 else 1
    assert np.median(np.diff(ready)) == pytest.approx(per * us * 1e-6, rel=1e-3)
    # a record leaves only after its last sample (ultra: and the next capsule's first one)
    last_sample = (per if atype == 0x84 else per - 1) * us * 1e-6
    assert ready[0] >= bench.chunks[0][0] + last_sample


def test_standard_nodes_compensate_valid_angles_only_and_flag_revolutions():
    bench = Bench(initial_pwm=660)
    bench.run_to(2.0)
    raw = bench.ask(P.encode_request(P.Command.SCAN), wait=0.5)
    _, events = decode(raw)
    nodes = [e for e in events if isinstance(e, P.Nodes)]
    flags = np.concatenate([n.sync_flag for n in nodes])
    assert flags[0] == 0 and 4 <= flags.sum() <= 6
    q = np.concatenate([n.quality for n in nodes])
    assert set(q.tolist()) == {60}  # room quality 15, << 2 in the HQ convention


def test_scan_waits_for_the_motor_but_force_scan_does_not():
    bench = Bench()
    raw = bench.ask(P.encode_request(P.Command.SCAN), wait=1.0)
    assert raw == bytes.fromhex("A5 5A 05 00 00 40 81")  # PWM 0: descriptor, no data
    raw = bench.ask(P.encode_request(P.Command.FORCE_SCAN), wait=0.1)
    assert len(raw) > 7 + 5 * 100
    bench.ask(P.encode_request(P.Command.STOP))
    bench.send(P.encode_motor_pwm(660))
    t_on = bench.t
    sent = bench.dev.records_sent
    bench.ask(P.encode_request(P.Command.SCAN), wait=0.0)
    first = None
    while first is None:
        bench.run_to(bench.t + 0.01)
        if bench.dev.records_sent > sent:
            first = bench.t - t_on
    assert 0.5 < first < 1.0  # spin-up: data once within 5 % of the target speed


def test_motor_frequency_follows_pwm():
    bench = Bench(initial_pwm=330)
    bench.run_to(3.0)
    assert bench.dev.speed(3.0) == pytest.approx(5.0, rel=1e-3)
    bench.send(P.encode_motor_pwm(660))
    bench.run_to(6.0)
    assert bench.dev.speed(6.0) == pytest.approx(10.0, rel=1e-3)


def test_any_request_ends_a_scan_and_stop_silences_promptly():
    bench = Bench(initial_pwm=660)
    bench.run_to(2.0)
    bench.ask(P.encode_express_scan(3), wait=0.3)
    raw = bench.ask(P.encode_request(P.Command.GET_HEALTH), wait=0.3)
    assert raw.endswith(bytes.fromhex("A5 5A 03 00 00 00 06 00 00 00"))
    assert bench.dev.scanning is None
    bench.ask(P.encode_express_scan(3), wait=0.3)
    t_stop = bench.t
    bench.send(P.encode_request(P.Command.STOP))
    bench.run_to(t_stop + 0.5)
    last_ready = max(r for r, _ in bench.chunks)
    assert last_ready <= t_stop + 1e-9
    assert bench.wire.line_free_at < t_stop + 0.015  # only the capsule on the wire drains


def test_accessory_board_commands_do_not_end_a_scan():
    bench = Bench(initial_pwm=660)
    bench.run_to(2.0)
    bench.ask(P.encode_express_scan(3), wait=0.2)
    bench.ask(P.encode_motor_pwm(661), wait=0.1)
    bench.ask(P.encode_acc_board_flag(), wait=0.1)
    assert bench.dev.scanning is not None and bench.dev.scanning.name == "Sensitivity"


def test_reset_boots_with_banner_and_ignores_rx_meanwhile():
    bench = Bench(boot_time=0.67)
    bench.send(P.encode_request(P.Command.RESET))
    t0 = bench.t
    early = bench.ask(P.encode_request(P.Command.GET_INFO), wait=0.3)
    assert early == b"" and bench.dev.state(bench.t) == "booting"
    banner = bench.run_to(t0 + 0.8)
    assert banner == b"RP LIDAR System.\r\nFirmware Ver 1.28 - rtm, HW Ver 7\r\nModel: 28\r\n"
    assert len(banner) == 64
    banner_ready = next(r for r, d in bench.chunks if d == banner)
    assert banner_ready == pytest.approx(t0 + 0.67)
    assert bench.ask(P.encode_request(P.Command.GET_INFO))[:7] == bytes.fromhex(
        "A5 5A 14 00 00 00 04"
    )


def test_protection_stop_answers_queries_ignores_scans_until_reset():
    bench = Bench(initial_pwm=660)
    bench.dev.inject("health", 0.0, duration=2.0, status="error", code=0x1234)
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7:] == bytes.fromhex("02 34 12")
    assert bench.ask(P.encode_express_scan(3)) == b""
    assert bench.ask(P.encode_request(P.Command.SCAN)) == b""
    bench.ask(P.encode_request(P.Command.RESET), wait=1.0)  # the fault lasts: found again
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7:] == bytes.fromhex("02 34 12")
    bench.run_to(2.0)
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7:] == bytes.fromhex("02 34 12")
    bench.ask(P.encode_request(P.Command.RESET), wait=1.0)  # over: RESET clears it
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7:] == b"\0\0\0"
    assert bench.ask(P.encode_express_scan(3))[:7] == bytes.fromhex("A5 5A 84 00 00 40 84")


def test_health_warning_keeps_scanning():
    bench = Bench(initial_pwm=660)
    bench.dev.inject("health", 0.0, duration=2.0, status="warning", code=7)
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7:] == bytes.fromhex("01 07 00")
    raw = bench.ask(P.encode_express_scan(3), wait=1.5)
    assert len(raw) > 7 + 132 * 10
    bench.run_to(2.01)  # a warning is live: it clears when its cause has gone
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[-3:] == b"\0\0\0"


def test_a_warning_ending_as_an_error_starts_leaves_the_error():
    bench = Bench()
    bench.dev.inject("health", 0.0, duration=1.0, status="warning", code=1)
    bench.dev.inject("health", 1.0, duration=1.0, status="error", code=2)  # starts, then ends
    bench.run_to(1.01)
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7:] == bytes.fromhex("02 02 00")
    bench.ask(P.encode_request(P.Command.RESET), wait=1.0)
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7:] == bytes.fromhex("02 02 00")


def test_dtr_asserted_stops_the_motor_unless_disabled():
    bench = Bench(initial_pwm=660)
    bench.dev.set_dtr(True, 0.0)
    bench.run_to(2.0)
    assert bench.dev.speed(2.0) == 0.0
    bench.dev.set_dtr(False, 2.0)
    bench.run_to(4.0)
    assert bench.dev.speed(4.0) == pytest.approx(10.0, rel=1e-3)
    plain = Bench(initial_pwm=660, dtr_stops_motor=False)
    plain.dev.set_dtr(True, 0.0)
    plain.run_to(2.0)
    assert plain.dev.speed(2.0) == pytest.approx(10.0, rel=1e-2)


def test_motor_stall_slows_the_samples_down_then_protection_stop_until_reset():
    bench = Bench(initial_pwm=660)
    bench.run_to(2.0)
    raw = bench.ask(P.encode_express_scan(3), wait=0.3)
    t_jam = bench.t
    bench.dev.inject("motor_stall", t_jam, duration=3.0)
    t_stop = t_jam + 0.25 * np.log(10.0 / STOPPED_HZ)  # the spin model's time constant
    raw += bench.run_to(t_stop + 0.5)
    assert bench.dev.speed(t_stop) == pytest.approx(STOPPED_HZ, rel=1e-3)
    _, events = decode(raw)
    q14 = np.concatenate([e.angle_z_q14 for e in events if isinstance(e, P.Nodes)])
    step = np.diff(np.unwrap(q14 * (90 / 16384), period=360.0))  # degrees per sample
    assert np.mean(step[:2000]) > 4 * np.mean(step[-300:]) > 0  # the rotor slows under it
    last = max(r for r, d in bench.chunks if len(d) == 132)
    assert t_jam + 0.5 < last <= t_stop + 1e-3  # data until the rotor has stopped, none after
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7:] == bytes([2, STALL_ERROR_CODE, 0])
    bench.ask(P.encode_request(P.Command.RESET), wait=1.0)  # still jammed: the stall again
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7] == 2
    bench.run_to(t_jam + 3.0)
    assert bench.ask(P.encode_express_scan(3)) == b""  # the jam cleared: still Protection Stop
    bench.ask(P.encode_request(P.Command.RESET), wait=1.0)
    assert bench.ask(P.encode_request(P.Command.GET_HEALTH))[7:] == b"\0\0\0"
    assert len(bench.ask(P.encode_express_scan(3), wait=1.5)) > 7 + 132 * 10  # spins again


def test_reboot_stops_the_stream_and_boots_with_power_on_defaults():
    bench = Bench(initial_pwm=0)
    bench.ask(P.encode_motor_pwm(660), wait=1.5)
    bench.ask(P.encode_express_scan(3), wait=0.5)
    bench.dev.inject("reboot", bench.t)
    t0 = bench.t
    after = bench.run_to(t0 + 1.0)
    assert [d for r, d in bench.chunks if r > t0] == [A2M8.banner]  # nothing else once down
    assert after.endswith(A2M8.banner)
    assert bench.dev.state(bench.t) == "idle" and bench.dev.pwm == 0
    assert bench.dev.speed(bench.t) < 10.0 * np.exp(-1.0 / 0.25) + 1e-9  # coasting down
    assert [(e["kind"], e["phase"], e["t"]) for e in bench.dev.fault_log] == [
        ("reboot", "start", round(t0, 6)),
        ("reboot", "end", round(t0, 6)),
    ]


def test_unplug_powers_off_then_powers_on_as_a_reboot():
    bench = Bench(initial_pwm=660)
    bench.ask(P.encode_express_scan(3), wait=1.5)
    bench.dev.inject("unplug", bench.t, duration=1.0)
    t0 = bench.t
    assert bench.dev.state(t0) == "off" and not bench.dev.present
    bench.dev.receive(P.encode_request(P.Command.GET_INFO), t0 + 0.1)
    bench.run_to(t0 + 0.9)
    assert [d for r, d in bench.chunks if r > t0] == []
    assert bench.run_to(t0 + 1.0 + 0.67 + 0.01).endswith(A2M8.banner)
    assert bench.dev.state(bench.t) == "idle" and bench.dev.stats()["unplugged_host_bytes"] == 2


def test_corruption_and_drops_are_counted_by_the_host():
    bench = Bench(initial_pwm=660, seed=3)
    bench.run_to(2.0)
    raw = bench.ask(P.encode_express_scan(3), wait=0.05)
    bench.dev.inject("corrupt", bench.t, rate=0.0002)
    bench.dev.inject("drop", bench.t, rate=0.0002)
    raw += bench.run_to(bench.t + 2.0)
    dec, events = decode(raw)
    assert dec.rejected_total > 0
    assert sum(len(e) for e in events if isinstance(e, P.Nodes)) > 0.8 * 2 * 7874
    assert dec.bytes_fed == dec.bytes_decoded + dec.rejected_total + dec.buffered
    stats = bench.dev.stats()
    assert stats["corrupted_bytes"] > 0 and stats["dropped_bytes"] > 0


def test_a_burst_arrives_in_the_stream():
    bench = Bench()
    bench.dev.inject("burst", 0.0, length=2)
    assert len(bench.run_to(0.01)) == 2


class CountingRoom:
    def __init__(self):
        self.calls = []

    def ranges(self, t, angle_cw):
        self.calls.append((len(t), float(np.min(t)), float(np.max(t))))
        return ROOM.ranges(t, angle_cw)


def test_source_is_queried_once_per_transmit_in_batches_never_ahead_of_time():
    room = CountingRoom()
    dev = RplidarA2(room, initial_pwm=660)
    dev.transmit(2.0)
    dev.receive(P.encode_express_scan(3), 2.0)
    for t in (2.1, 2.2, 2.2 + 1 / 240):
        dev.transmit(t)
        assert room.calls[-1][2] <= t  # samples are measured when they are due, not before
    assert len(room.calls) == 3
    expected = [(2.1 - 2.002) / 127e-6, 0.1 / 127e-6, 1 / 240 / 127e-6]  # one per 127 µs
    assert [n for n, _, _ in room.calls] == pytest.approx(expected, abs=1.01)
    assert room.calls[1][1] > room.calls[0][2]  # each sample is measured once


def test_sdk2_start_scan_conversation_reaches_streaming():
    """Steps 1–19 of the reference's SDK 2.x conversation (§8), with its sleeps."""
    bench = Bench()
    at = bench.ask
    assert at(bytes.fromhex("A5 50"), 0.01)[6] == 0x04
    assert at(bytes.fromhex("A5 FF 04 00 00 00 00 5E"), 0.01).endswith(b"\x01\0\0\0")
    assert at(bytes.fromhex("A5 50"), 0.01)[6] == 0x04
    assert at(bytes.fromhex("A5 52"), 0.01)[7] == 0
    assert at(bytes.fromhex("A5 84 04 01 00 00 00 24"), 2.0) == b""  # SDK waits 2 s, PWM 600
    for frame, wait in [("A5 F0 02 58 02 0D", 0.01), ("A5 25", 0.1), ("A5 F0 02 00 00 57", 0.01)]:
        assert at(bytes.fromhex(frame), wait) == b""
    assert at(bytes.fromhex("A5 50"), 0.01)[6] == 0x04
    assert at(bytes.fromhex("A5 50"), 0.01)[6] == 0x04
    assert at(bytes.fromhex("A5 84 04 7C 00 00 00 59"), 0.01)[-2:] == b"\x03\x00"
    for frame, wait in [("A5 25", 0.1), ("A5 F0 02 00 00 57", 0.01)]:
        assert at(bytes.fromhex(frame), wait) == b""
    assert at(bytes.fromhex("A5 50"), 0.01)[6] == 0x04
    for conf in ("71", "74", "75", "7F"):
        frame = P.encode_lidar_conf(int(conf, 16), 3)
        assert at(frame, 0.01)[7] == int(conf, 16)
    assert at(bytes.fromhex("A5 84 04 01 00 00 00 24"), 2.0) == b""
    assert at(bytes.fromhex("A5 F0 02 58 02 0D"), 0.01) == b""
    raw = at(bytes.fromhex("A5 82 05 03 00 00 00 00 21"), 2.0)
    assert raw[:7] == bytes.fromhex("A5 5A 84 00 00 40 84")
    dec, events = decode(raw)
    assert dec.rejected_total == 0
    assert sum(len(e) for e in events if isinstance(e, P.Nodes)) > 5000


def test_unknown_command_ends_a_scan_but_a_bad_checksum_frame_does_not():
    bench = Bench(initial_pwm=660)
    bench.run_to(2.0)
    bench.ask(P.encode_express_scan(3), wait=0.1)
    bad = P.encode_motor_pwm(0)[:-1] + b"\x00"  # wrong checksum: no effect at all
    bench.ask(bad, wait=0.1)
    assert bench.dev.scanning is not None and bench.dev.pwm == 660
    bench.ask(bytes.fromhex("A5 33"), wait=0.1)  # unknown: no answer
    assert bench.dev.scanning is None


@pytest.mark.parametrize("frame", [P.encode_request(P.Command.SCAN), P.encode_express_scan(3)])
def test_output_does_not_depend_on_how_often_transmit_is_called(frame):
    def run(rate: float):
        dev = RplidarA2(ROOM, initial_pwm=660, seed=3)
        dev.transmit(1.0)
        dev.receive(frame, 1.0)
        chunks = []
        for i in range(1, int(rate) + 1):
            chunks += dev.transmit(1.0 + i / rate)
        return chunks

    fast, slow = run(240.0), run(60.0)
    assert [r for r, _ in fast] == pytest.approx([r for r, _ in slow], abs=1e-12)
    assert b"".join(d for _, d in fast) == b"".join(d for _, d in slow)
