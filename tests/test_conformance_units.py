"""`dcl_hil.conformance` without any device: the probes against transcripts written from the
reference's own byte strings, the engine's handling of quiet devices, the timing bounds, the
report formats and the CLI's argument errors."""

from __future__ import annotations

import collections
import json
import math
import pathlib
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from dcl_hil import cli
from dcl_hil.conformance import can as can_checks
from dcl_hil.conformance import lidar, md49
from dcl_hil.conformance.probe import (
    Capture,
    Context,
    Exchange,
    LinkLost,
    Probe,
    drive,
    envelope_rate,
    line_share,
)
from dcl_hil.conformance.report import CheckResult, Report

REPO = pathlib.Path(__file__).resolve().parents[1]
BT = 10 / 115200


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# -- the queries probe against the reference's bytes (rplidar-a2-protocol.md §6, §11) -------
def conf_request(conf_type: int, mode_id: int, checksum: int) -> bytes:
    return bytes([0xA5, 0x84, 0x06, conf_type, 0, 0, 0, mode_id, 0, checksum])


def conf_reply(conf_type: int, value: bytes) -> bytes:
    head = h("A5 5A") + struct.pack("<I", 4 + len(value)) + b"\x20"
    return head + bytes([conf_type, 0, 0, 0]) + value


# §6.2: id, name, answer type, µs per sample as Q8; request checksums listed for ids 0..4
MODES = [
    (0, "Standard", 0x81, 130048),
    (1, "Express", 0x82, 65024),
    (2, "Boost", 0x84, 32512),
    (3, "Sensitivity", 0x84, 32512),
    (4, "Stability", 0x84, 51456),
]
CHECKSUMS = {0x71: "56 57 54 55 52", 0x74: "53 52 51 50 57", 0x75: "52 53 50 51 56"}
CHECKSUMS[0x7F] = "58 59 5A 5B 5C"


def a2m8_transcript() -> dict[bytes, bytes]:
    replies = {
        h("A5 50"): h(
            "A5 5A 14 00 00 00 04 28 1C 01 07 A7 D2 9B C1 E8 83 9E F2 C0 E6 9E F7 36 60 1D 05"
        ),
        h("A5 52"): h("A5 5A 03 00 00 00 06 00 00 00"),
        h("A5 59"): h("A5 5A 04 00 00 00 15 FC 01 FE 00"),
        h("A5 FF 04 00 00 00 00 5E"): h("A5 5A 04 00 00 00 FF 01 00 00 00"),
        h("A5 84 04 70 00 00 00 55"): h("A5 5A 06 00 00 00 20 70 00 00 00 05 00"),
        h("A5 84 04 7C 00 00 00 59"): h("A5 5A 06 00 00 00 20 7C 00 00 00 03 00"),
    }
    for mode_id, name, answer, us_q8 in MODES:
        sums = {t: h(c)[mode_id] for t, c in CHECKSUMS.items()}
        for conf_type, value in (
            (0x71, struct.pack("<I", us_q8)),
            (0x74, h("00 10 00 00")),  # 16 m
            (0x75, bytes([answer])),
            (0x7F, name.encode() + b"\0"),
        ):
            replies[conf_request(conf_type, mode_id, sums[conf_type])] = conf_reply(
                conf_type, value
            )
    return replies


def transcript(replies: dict[bytes, bytes], log: list | None = None):
    """An `exchange` that answers each request from `replies`, at the line rate, 2 ms later."""
    clock = [0.0]

    def exchange(ex: Exchange) -> Capture:
        if log is not None:
            log.append(ex.send)
        clock[0] += 0.01
        t0 = clock[0]
        reply = replies.get(ex.send, b"")
        if not reply:
            return Capture(t0, (), t0 + ex.timeout)
        t = t0 + 0.002 + len(reply) * BT
        return Capture(t0, ((t, reply),), t + ex.grace)

    return exchange


def run_queries(replies: dict[bytes, bytes]) -> tuple[dict[str, CheckResult], lidar.LidarContext]:
    ctx = lidar.LidarContext(byte_time=BT)
    results = drive(
        lidar.PROBES[:1], transcript(replies), ctx, ping=lidar.PING, silent_reason="quiet"
    )
    return {r.name: r for r in results}, ctx


def test_the_reference_a2m8_answers_pass_every_query_check():
    results, ctx = run_queries(a2m8_transcript())
    assert [n for n, r in results.items() if not r.passed] == []
    assert [(m.id, m.name, m.answer_type, m.us_per_sample) for m in ctx.modes] == [
        (i, name, answer, q8 / 256) for i, name, answer, q8 in MODES
    ]
    assert ctx.typical.name == "Sensitivity"
    assert results["lidar.get_info"].measured == "A2M8 (0x28), fw 1.28, HW 7"


def test_a_descriptor_after_a_stray_a5_is_found():  # the SDK's hunt misses A5 A5 5A (§10)
    replies = a2m8_transcript()
    replies[h("A5 52")] = b"\xa5" + replies[h("A5 52")]
    assert run_queries(replies)[0]["lidar.get_health"].passed


@pytest.mark.parametrize(
    ("request_hex", "reply_hex", "check", "why"),
    [
        ("A5 52", "A5 5A 03 00 00 00 06 00 00 00 00", "lidar.get_health", "1 bytes after"),
        ("A5 52", "A5 5A 03 00 00 00 07 00 00 00", "lidar.get_health", "type 0x07"),
        ("A5 52", "A5 5A 03 00 00 00 06 02 10 00", "lidar.get_health", "status 2"),
        ("A5 59", "A5 5A 04 00 00 00 15 DC 01 FE 00", "lidar.get_samplerate", "Tstd 476"),
        ("A5 59", "A5 5A 05 00 00 00 15 FC 01 FE 00 00", "lidar.get_samplerate", "length 5"),
        ("A5 84 04 7C 00 00 00 59", "A5 5A 06 00 00 00 20 70 00 00 00 03 00",
         "lidar.conf.typical_mode", "echoed type 0x70"),
        ("A5 84 04 7C 00 00 00 59", "A5 5A 06 00 00 00 20 7C 00 00 00 09 00",
         "lidar.conf.typical_mode", "not a mode"),
        ("A5 50", "A5 5A 14 00 00 00 04 18 1D 01 07" + " 00" * 16, "lidar.get_info", "not an A2"),
        ("A5 FF 04 00 00 00 00 5E", "A5 5A 04 00 00 00 FF 00 00 00 00",
         "lidar.get_acc_board_flag", "bit 0 clear"),
    ],
)  # fmt: skip
def test_each_broken_reply_fails_its_check_and_only_its_check(request_hex, reply_hex, check, why):
    replies = a2m8_transcript()
    replies[h(request_hex)] = h(reply_hex)
    results, _ = run_queries(replies)
    assert [n for n, r in results.items() if not r.passed] == [check]
    assert why in results[check].detail


def test_a_mode_name_without_its_nul_fails_the_mode_table():
    replies = a2m8_transcript()
    replies[conf_request(0x7F, 2, 0x5A)] = conf_reply(0x7F, b"Boost")
    results, ctx = run_queries(replies)
    assert [n for n, r in results.items() if not r.passed] == ["lidar.conf.mode_table"]
    assert "NUL-terminated" in results["lidar.conf.mode_table"].detail
    assert [m.name for m in ctx.modes] == ["Standard", "Express", "Sensitivity", "Stability"]


def test_legacy_firmware_without_conf_passes_with_the_legacy_table():
    replies = a2m8_transcript()
    replies[h("A5 50")] = h("A5 5A 14 00 00 00 04 28 14 01 02") + bytes(range(1, 17))  # fw 1.20
    for key in [k for k in replies if k[1] == 0x84]:
        del replies[key]
    results, ctx = run_queries(replies)
    assert all(r.passed for r in results.values())
    assert [(m.name, m.answer_type) for m in ctx.modes] == [("Standard", 0x81), ("Express", 0x82)]
    assert ctx.legacy and ctx.typical.name == "Express"


# -- the engine ---------------------------------------------------------------------------
def test_a_silent_lidar_costs_a_handful_of_exchanges_and_fails_every_check_saying_why():
    sent: list[bytes] = []
    ctx = lidar.LidarContext(byte_time=BT)
    results = drive(
        lidar.PROBES, transcript({}, sent), ctx, ping=lidar.PING, silent_reason=lidar.STOPPED
    )
    requests = [s for s in sent if s]  # (a listen before the first STOP writes nothing)
    assert len(requests) <= 4  # STOP, GET_INFO, then the cleanup's STOP and PWM 0
    assert requests[-1] == h("A5 F0 02 00 00 57")
    assert len(results) == 25 and not any(r.passed for r in results)
    assert all("baud rate" in r.detail and "5 V" in r.detail for r in results)


def probe_of(names: tuple[str, ...], requests: list[bytes]) -> Probe:
    def run(ctx):
        for name, request in zip(names, requests, strict=True):
            cap = yield Exchange(request, timeout=0.1, done=bool)
            ctx.record(name, bool(cap.chunks), f"{len(cap.data)} bytes", "a reply")

    return Probe(lambda ctx: names, run)


def test_after_three_unanswered_requests_an_unanswered_ping_ends_the_run():
    names = tuple(f"x.{i}" for i in range(6))
    probes = [probe_of(names, [bytes([i]) for i in range(6)]), probe_of(("y.0",), [b"y"])]
    sent: list[bytes] = []
    ping = Exchange(b"ping", timeout=0.1, done=bool)
    results = drive(probes, transcript({b"\x00": b"ok"}, sent), Context(BT), ping=ping,
                    silent_reason="gone: check the cable")  # fmt: skip
    assert sent == [b"\x00", b"\x01", b"\x02", b"\x03", b"ping"]
    assert [r.passed for r in results] == [True, False, False, False, False, False, False]
    assert results[-1].detail == "not run: gone: check the cable"


def test_a_device_that_answers_the_ping_is_not_given_up():  # Protection Stop ignores scans only
    names = tuple(f"x.{i}" for i in range(4))
    sent: list[bytes] = []
    ping = Exchange(b"ping", timeout=0.1, done=bool)
    drive([probe_of(names, [b"a", b"b", b"c", b"d"])], transcript({b"ping": b"ok"}, sent),
          Context(BT), ping=ping, silent_reason="gone")  # fmt: skip
    assert sent == [b"a", b"b", b"c", b"ping", b"d"]


def test_a_link_that_fails_ends_the_run_naming_the_failure():
    def broken(ex):
        raise LinkLost("/dev/ttyUSB0: device reports readiness to read but returned no data")

    probes = [probe_of(("x.0",), [b"a"])]
    results = drive(probes, broken, Context(BT), ping=Exchange(), silent_reason="-")
    assert "the link failed: /dev/ttyUSB0" in results[0].detail


# -- timing bounds --------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_envelope_rate_sees_through_late_reads(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(0, 1.0, 0.004)
    late = t + np.where(rng.random(len(t)) < 0.1, rng.exponential(0.02, len(t)), 0.0)
    late[-60:] += 0.08  # the host falls behind for the last quarter of the window
    arrivals = np.maximum.accumulate(late).tolist()
    points = list(zip(arrivals, (7874 * t).astype(int).tolist(), strict=True))
    fitted = np.polyfit(arrivals, [c for _, c in points], 1)[0]
    assert envelope_rate(points) == pytest.approx(7874, rel=0.002)
    assert abs(fitted / 7874 - 1) > 0.03  # what a least-squares rate would have reported


def test_line_share_is_one_sided():
    paced = [(0.01 + k * 0.01, 115) for k in range(100)]  # 11 500 B/s, as a line at 115200
    bursty_but_paced = [(0.5, 5750), (1.0, 5750)]  # a host that read twice, late
    unpaced = [(0.01, 2000)]
    assert line_share(0.0, paced, BT) <= 1.0
    assert line_share(0.0, bursty_but_paced, BT) <= 1.0
    assert line_share(0.0, unpaced, BT) > 10


# -- report formats -------------------------------------------------------------------------
def sample_report() -> Report:
    return Report(
        {"kind": "lidar", "port": "/dev/ttyUSB0"},
        [
            CheckResult("lidar.get_info", True, "A2M8", "A2"),
            CheckResult("lidar.stop", False, "went on", "silence", "the stream went on"),
            CheckResult("lidar.reset", False, "no banner", "banner", "the stream went on"),
        ],
        1.5,
    )


def test_json_has_the_documented_shape():
    doc = json.loads(json.dumps(sample_report().to_dict()))
    assert doc["passed"] is False and doc["device"]["kind"] == "lidar"
    assert doc["checks"][1] == {
        "name": "lidar.stop",
        "passed": False,
        "measured": "went on",
        "expected": "silence",
        "detail": "the stream went on",
    }


def test_junit_counts_failures_and_names_every_check():
    root = ET.fromstring(sample_report().junit_xml())  # noqa: S314 (our own output)
    suite = root.find("testsuite")
    assert (root.tag, suite.get("tests"), suite.get("failures")) == ("testsuites", "3", "2")
    cases = suite.findall("testcase")
    assert [c.get("name") for c in cases] == ["lidar.get_info", "lidar.stop", "lidar.reset"]
    assert [c.find("failure") is not None for c in cases] == [False, True, True]
    assert cases[1].find("failure").get("message") == "the stream went on"


def test_the_table_says_a_shared_reason_once():
    text = sample_report().table()
    assert text.splitlines()[0].split() == ["check", "result", "measured", "expected"]
    assert "1/3 checks passed" in text
    assert "  lidar.stop and 1 more: the stream went on" in text


def test_every_check_name_is_documented():
    doc = (REPO / "docs" / "testing.md").read_text()
    for checks in (lidar.CHECKS, md49.CHECKS, can_checks.CHECKS):
        for name, (_, section) in checks.items():
            assert f"`{name}`" in doc, name
            assert section.split(",")[0] in doc


# -- the CLI --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["lidar", "--port", "nope://x"], "--port: 'nope://x': invalid URL"),
        (["lidar", "--port", "/dev/null", "--json", "/no/such/dir/r.json"], "--json: cannot"),
        (["lidar", "--port", "/dev/null", "--baud", "0"], "--baud: must be > 0"),
        (["can", "--can", "can0"], "--can: expected INTERFACE:CHANNEL"),
        (["can", "--can", "virtual:x", "--duration", "-1"], "--duration: must be > 0"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(argv, message, capsys):
    assert cli.main(["conformance", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dcl-hil: error: " + message)


def test_a_port_that_cannot_be_opened_is_a_failed_run_with_its_report(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert cli.main(["conformance", "md49", "--port", "/dev/ttyNOPE0", "--json", str(out)]) == 1
    doc = json.loads(out.read_text())
    assert doc["passed"] is False and len(doc["checks"]) == 27
    assert all("cannot open '/dev/ttyNOPE0'" in c["detail"] for c in doc["checks"])
    assert "0/27 checks passed" in capsys.readouterr().out


def test_a_stale_a5_5a_before_the_stream_is_not_taken_for_its_descriptor():
    """The tail of a previous stream, still in flight when a SCAN goes out, holds `A5 5A` by
    chance: taken for the descriptor, its queued bytes looked 4.6× faster than the line (seen
    in CI). The stream starts at the expected descriptor; bytes then come at the line rate."""
    from dcl_hil.conformance.lidar import analyze_stream
    from dcl_hil.drivers.rplidar import protocol as P

    bt = 10 / 115200
    stale = bytes(40) + b"\xa5\x5a" + bytes(2000)  # a burst, all at once, right after the write
    descriptor = P.encode_stream_descriptor(P.AnswerType.MEASUREMENT)
    nodes = P.encode_nodes([1] + [0] * 199, [10] * 200, list(range(0, 200 * 64, 64)), [999] * 200)
    t0 = 1.0
    chunks = [(t0 + 0.001, stale)]
    t = t0 + 0.001 + len(stale) * bt
    for k in range(0, len(descriptor + nodes), 50):
        piece = (descriptor + nodes)[k : k + 50]
        t += len(piece) * bt
        chunks.append((t, piece))
    res = analyze_stream([Capture(t0, tuple(chunks), t + 0.01)], bt, t0, descriptor)
    assert res.descriptor == descriptor and res.line_share <= 1.0
    assert analyze_stream([Capture(t0, tuple(chunks), t + 0.01)], bt, t0).line_share > 1.5


def test_a_stale_a5_5a_neither_ends_the_wait_for_a_stream_nor_dates_its_start():
    """The same stale tail seen by the probes that wait for a stream: the wait ends on data
    after the expected descriptor, and the start latency is measured from that descriptor."""
    from dcl_hil.drivers.rplidar import protocol as P

    bt = 10 / 115200
    stale = bytes(40) + b"\xa5\x5a" + bytes(2000)
    descriptor = P.encode_stream_descriptor(P.AnswerType.MEASUREMENT)
    nodes = P.encode_nodes([1] + [0] * 19, [10] * 20, list(range(0, 20 * 64, 64)), [999] * 20)
    t0 = 1.0
    real_at = t0 + 0.5  # the real stream starts half a second after the write
    ctx = lidar.LidarContext(byte_time=bt)
    steps = lidar._stream(ctx, P.encode_request(P.Command.SCAN), P.AnswerType.MEASUREMENT, 2, 0.1)
    first = next(steps)
    assert not first.done(stale)  # 2 000 bytes after a stale A5 5A: still waiting
    assert first.done(stale + descriptor + nodes)
    start = Capture(t0, ((t0 + 0.001, stale), (real_at, descriptor + nodes)), real_at + 0.01)
    steps.send(start)  # the steady window
    steps.send(Capture(real_at, (), real_at + 0.1))  # STOP
    with pytest.raises(StopIteration) as stop:
        steps.send(Capture(real_at + 0.1, (), real_at + 0.16))
    res, waited = stop.value.value
    assert res.descriptor == descriptor
    assert waited == pytest.approx(real_at - t0)  # not the stale tail's 1 ms


# -- a stream's tail still in flight after STOP ---------------------------------------------
def chance_descriptor_nodes() -> bytes:
    """20 standard nodes whose bytes hold `A5 5A 05 00 00 40 81`, the SCAN/FORCE_SCAN
    descriptor: a distance's high byte A5, a node of quality 22 at 2/64° and 4096 mm, a start
    node of quality 32. Rare in a real stream, and never to be taken for a stream's start."""
    from dcl_hil.drivers.rplidar import protocol as P

    start, quality = np.zeros(20, int), np.full(20, 40)
    angle, dist = np.arange(20) * 1100, np.full(20, 4000)
    dist[17] = 0xA510
    quality[18], angle[18], dist[18] = 22, 2, 0x4000
    quality[19], start[19] = 32, 1
    return P.encode_nodes(start, quality, angle, dist)


class LaggingLidar:
    """A pyserial-like port on a simulated clock, before a scripted A2 whose bytes reach the
    host `lag` s after they leave it (a USB adapter's buffer, ser2net over a busy network).

    SCAN and FORCE_SCAN stream `chance_descriptor_nodes` at `rate` of the line; any request
    (STOP too unless `ignores_stop`) ends the stream at once, but what had left still arrives.
    Other requests are answered from `replies`, 2 ms later."""

    timeout = 0.005

    def __init__(
        self, replies=None, *, lag=0.08, burst=0.0, rate=0.85, ignores_stop=False, streaming=False
    ):
        from dcl_hil.drivers.rplidar import protocol as P

        self.P, self.replies, self.lag, self.rate = P, replies or {}, lag, rate
        self.burst = burst
        self.ignores_stop = ignores_stop
        self.now, self.queue = 0.0, collections.deque()  # (arrival, bytes, left), in order
        if streaming:  # left scanning by an earlier host
            self._stream(-1.0, b"")

    def _stream(self, t: float, descriptor: bytes) -> None:
        nodes = chance_descriptor_nodes()
        per = len(nodes) * BT / self.rate
        self._send(t + 0.002, descriptor)
        t0 = t + 0.002 + self.lag
        for k in range(int(3 / per)):
            self.queue.append((self._at(t0 + (k + 1) * per), nodes, t0 - self.lag + k * per))

    def _at(self, t: float) -> float:
        """When what reached the adapter at `t` reaches the host: in bursts every `burst` s."""
        return math.ceil(t / self.burst - 1e-9) * self.burst if self.burst else t

    def _send(self, t_left: float, data: bytes) -> None:
        if data:
            self.queue.append((self._at(t_left + self.lag + len(data) * BT), data, t_left))

    @property
    def in_waiting(self) -> int:
        return sum(len(d) for t, d, _ in self.queue if t <= self.now)

    def read(self, n: int) -> bytes:
        if not self.queue or self.queue[0][0] > self.now:  # wait for a byte, up to the timeout
            self.now = min(self.now + self.timeout, self.queue[0][0] if self.queue else math.inf)
        out = bytearray()
        while self.queue and self.queue[0][0] <= self.now and len(out) < n:
            t, data, left = self.queue.popleft()
            take = n - len(out)
            out += data[:take]
            if len(data) > take:
                self.queue.appendleft((t, data[take:], left))
        return bytes(out)

    def write(self, data: bytes) -> None:
        P, t = self.P, self.now
        cmd = data[1] if len(data) > 1 else None
        if not (self.ignores_stop and cmd == P.Command.STOP):
            self.queue = collections.deque(c for c in self.queue if c[2] <= t)  # what had left
        if cmd in (P.Command.SCAN, P.Command.FORCE_SCAN):
            self._stream(t, P.encode_stream_descriptor(P.AnswerType.MEASUREMENT))
        else:
            self._send(t + 0.002, self.replies.get(data, b""))


def lagging(port: LaggingLidar):
    """The real `PortLink` over `port`, and the (exchange, capture) pairs it carried."""
    from dcl_hil.conformance import PortLink

    link, log = PortLink(port, clock=lambda: port.now), []

    def exchange(ex: Exchange) -> Capture:
        log.append((ex, link.exchange(ex)))
        return log[-1][1]

    return exchange, log


def scan_then_force_scan(ctx):
    from dcl_hil.drivers.rplidar import protocol as P

    for command in (P.Command.SCAN, P.Command.FORCE_SCAN):
        yield from lidar._stream(ctx, P.encode_request(command), P.AnswerType.MEASUREMENT, 2, 0.3)


@pytest.mark.parametrize("burst", [0.0, 0.016, 0.032])  # paced; FTDI's latency timer; twice
def test_a_scan_tail_in_flight_after_stop_is_not_taken_for_the_force_scan_stream(burst):
    """CI's suspect, made deterministic: SCAN, STOP, FORCE_SCAN (the same descriptor), on a link
    80 ms late that delivers in `burst`s. The SCAN's last bytes arrive after STOP; listened to
    for a fixed 60 ms, some came after the FORCE_SCAN request, a chance copy of the descriptor
    among them: taken for the stream's start, the burst behind it was up to 9.6 times what the
    line carried since the request. Read until the line is quiet (judged on the stream's own
    pauses, so a burst's gap is not silence), they stay with the SCAN."""
    from dcl_hil.drivers.rplidar import protocol as P

    descriptor = P.encode_stream_descriptor(P.AnswerType.MEASUREMENT)
    assert descriptor in chance_descriptor_nodes() * 2
    exchange, log = lagging(LaggingLidar(lag=0.08, burst=burst))
    ctx = lidar.LidarContext(byte_time=BT)
    probe = Probe(lambda c: (), scan_then_force_scan)
    drive([probe], exchange, ctx, ping=Exchange(), silent_reason="-")
    assert [share <= lidar.LINE_TOL for _, share in ctx.line_shares] == [True, True], (
        ctx.line_shares
    )
    force = next(cap for ex, cap in log if ex.send == P.encode_request(P.Command.FORCE_SCAN))
    assert force.data.startswith(descriptor)  # nothing of the SCAN before its descriptor
    assert ctx.unsettled == []


def test_a_stream_faster_than_the_line_is_still_caught_after_a_settled_stop():
    """Reading a STOP's tail hides nothing: a device streaming at 1.5 times the line still
    fails `lidar.line_rate`, for both streams."""
    exchange, _ = lagging(LaggingLidar(lag=0.01, rate=1.5))
    ctx = lidar.LidarContext(byte_time=BT)
    timing = lidar.PROBES[-2]
    probes = [Probe(lambda c: (), scan_then_force_scan), timing]
    results = drive(probes, exchange, ctx, ping=Exchange(), silent_reason="-")
    line = next(r for r in results if r.name == "lidar.line_rate")
    assert not line.passed
    assert "stream A5 20: 1" in line.detail and "stream A5 21: 1" in line.detail, line.detail


@pytest.mark.parametrize("burst", [0.0, 0.032])
def test_a_stream_left_running_whose_tail_outlasts_the_first_stop_does_not_garble_get_info(burst):
    """A run starting on a lidar an earlier host left scanning, 150 ms behind its link: its tail
    (a chance `A5 5A` in it) kept coming after the first STOP's fixed 100 ms, and GET_INFO's
    reply was looked for from that `A5 5A` on: garbage, and the whole run aborted."""
    port = LaggingLidar(a2m8_transcript(), lag=0.15, burst=burst, streaming=True)
    exchange, _ = lagging(port)
    ctx = lidar.LidarContext(byte_time=BT)
    results = drive(lidar.PROBES[:1], exchange, ctx, ping=lidar.PING, silent_reason="quiet")
    assert [r.name for r in results if not r.passed] == []
    assert ctx.aborted is None and ctx.unsettled == []


def test_a_lidar_still_talking_after_a_stream_stop_fails_the_stop_check_naming_that_stream():
    """A device that ignores STOP: the line never settles after a stream's STOP, which
    `lidar.stop` names, even where a later request ends the stream (and after it was judged)."""
    from dcl_hil.drivers.rplidar import protocol as P

    exchange, _ = lagging(LaggingLidar(lag=0.01, ignores_stop=True))
    ctx = lidar.LidarContext(byte_time=BT)
    ctx.record("lidar.stop", True, "-", "-")
    drive(
        [Probe(lambda c: (), scan_then_force_scan)],
        exchange,
        ctx,
        ping=Exchange(),
        silent_reason="-",
    )
    scan = P.encode_request(P.Command.SCAN).hex(" ").upper()
    assert len(ctx.unsettled) == 2 and ctx.unsettled[0].startswith(f"stream {scan}: still talking")
    stop = ctx.results["lidar.stop"]
    assert not stop.passed and "still talking" in stop.detail
