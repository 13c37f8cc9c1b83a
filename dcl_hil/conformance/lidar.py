"""RPLIDAR A2 conformance: the probes behind `dcl-hil conformance lidar`.

Each probe sends the requests of `rplidar-a2-protocol.md` (sections quoted in `CHECKS`), checks
the reply framing and descriptor byte for byte, decodes streams with the project's own decoder
(`drivers.rplidar.protocol`, public names only) and records the figures. Order: queries (identity,
health, scan-mode table, sample rate, accessory board) → every scan mode streamed at the default
PWM (the typical mode first: it carries the spin-up) → FORCE_SCAN → STOP, and "any request ends a
scan" → motor control → RESET → line rate and reply latency over everything captured → cleanup
(STOP, PWM 0: the device is left as the SDK's `stop()` leaves it).

Tolerances are one-sided where host timing could blur them: a reply cannot complete sooner than
its bytes take on the line, whatever the host's scheduling, so "no faster than the line rate" is
judged on reply times and on stream rates over half-second spans.
"""

from __future__ import annotations

import re
import statistics
import struct
from collections import Counter
from collections.abc import Callable, Generator
from dataclasses import dataclass, field

from dcl_hil.conformance.probe import (
    Capture,
    Context,
    Exchange,
    Probe,
    envelope_rate,
    fixed,
    line_share,
    record_latency,
    settle,
    settled,
    too_fast,
)
from dcl_hil.drivers.rplidar.protocol import (
    DEFAULT_MOTOR_PWM,
    NODE_LEN,
    RECORD_LEN,
    AnswerType,
    Command,
    ConfType,
    Decoder,
    Descriptor,
    DeviceInfo,
    Health,
    Nodes,
    SampleRate,
    ScanAssembler,
    ScanMode,
    encode_descriptor,
    encode_express_scan,
    encode_lidar_conf,
    encode_motor_pwm,
    encode_request,
    encode_stream_descriptor,
)
from dcl_hil.samples import Scan

REF = "rplidar-a2-protocol.md"
BAUDRATE = 115200
REPLY_TIMEOUT = 1.0  # s for a single response (the SDK allows 0.5 s at connect, 2 s otherwise)
GRACE = 0.02  # s listened after a complete reply, for bytes that should not be there
LATENCY_LIMIT = 0.5  # s: the SDK's connect-time timeout (§7.3)
SAMPLE_RATE_TOL = 0.05
SCAN_RATE_HZ, SCAN_RATE_TOL = 10.0, 0.15  # at PWM 660 (§6.4: 660 ≈ 10 Hz, datasheet typical)
LOW_PWM = 500
STOP_LIMIT = 0.1  # s from STOP to the last byte (the SDK waits 100 ms, §7.1)
SETTLE_LIMIT = 0.5  # s a STOP gets for the line to go quiet (the STOP check listens as long)
LINE_TOL = 1.01  # a stream's bytes since its request over what the line carried (clock rounding)
BANNER_TIMEOUT = 2.5  # s (A1M8: 0.67 s, §7.2)
WINDOW, QUICK_WINDOW = 1.0, 0.8  # s of steady stream measured per mode
SPIN_UP_TIMEOUT, START_TIMEOUT = 3.0, 2.0
MIN_REVOLUTIONS = 2
_MAX_SINGLE = 1024  # a longer single-response descriptor is noise (as the decoder treats it)
_REFERENCE_MODES = ("standard", "express", "boost", "sensitivity", "stability")  # §6.2

CHECKS: dict[str, tuple[str, str]] = {
    "lidar.get_info": (
        "GET_INFO `A5 50`: descriptor `A5 5A 14 00 00 00 04`, 20 bytes, model major 2 (A2)",
        "§3.6",
    ),
    "lidar.get_health": (
        "GET_HEALTH `A5 52`: descriptor `A5 5A 03 00 00 00 06`, 3 bytes, status 0 (Good)",
        "§3.7",
    ),
    "lidar.conf.mode_count": (
        "GET_LIDAR_CONF 0x70: type echo + u16 count (fw ≥ 1.24; earlier firmware: no answer)",
        "§3.9",
    ),
    "lidar.conf.typical_mode": ("GET_LIDAR_CONF 0x7C: a mode id of the table", "§3.9, §6.2"),
    "lidar.conf.mode_table": (
        "0x71/0x74/0x75/0x7F per mode: µs per sample, max distance, answer type 0x81/0x82/0x84, "
        "NUL-terminated unique name; every reply `A5 5A <4+n> 00 00 00 20` with the type echoed",
        "§3.9, §6.2",
    ),
    "lidar.get_samplerate": (
        "GET_SAMPLERATE `A5 59`: `A5 5A 04 00 00 00 15`, 4 bytes; Tstd/Texp equal to the "
        "Standard/Express µs per sample of the mode table (fw ≥ 1.17)",
        "§3.8",
    ),
    "lidar.get_acc_board_flag": (
        "GET_ACC_BOARD_FLAG `A5 FF 04 00 00 00 00 5E`: `A5 5A 04 00 00 00 FF`, bit 0 set "
        "(PWM motor control)",
        "§3.10",
    ),
    "lidar.scan.<mode>": (
        "each scan mode streamed (SCAN for 0x81, EXPRESS_SCAN with the mode id otherwise; "
        "legacy firmware: working mode 0): the exact stream descriptor for its answer type, "
        "every record decoded with no checksum, sync-nibble or check-bit failure, "
        f"≥ {MIN_REVOLUTIONS} whole revolutions",
        "§3.4, §3.5, §4, §5",
    ),
    "lidar.sample_rate.<mode>": (
        "samples per second over the steady stream within 5 % of the advertised µs per sample",
        "§3.8, §3.9, §6.2",
    ),
    "lidar.scan_rate": ("rotation of the typical mode at PWM 660: 10 Hz ± 15 %", "§6.4"),
    "lidar.force_scan": (
        "FORCE_SCAN `A5 21`: `A5 5A 05 00 00 40 81`, nodes decode with no failure",
        "§3.4",
    ),
    "lidar.stop": (
        "STOP `A5 25` ends the stream: last byte ≤ 100 ms after STOP, then silence; and the "
        f"line goes quiet within {SETTLE_LIMIT:g} s after every STOP of the run",
        "§3.2, §7.1",
    ),
    "lidar.request_ends_scan": (
        "GET_HEALTH during a scan is answered and ends the scan (nothing after the reply)",
        "§2.3",
    ),
    "lidar.motor_control": (
        f"SET_MOTOR_PWM: PWM {LOW_PWM} turns slower than PWM 660; PWM 0: no data (the "
        "rotation is not stable)",
        "§3.10, §6.4",
    ),
    "lidar.reset": (
        "RESET `A5 40`: no descriptor, the ASCII banner `RP LIDAR System.` … within 2.5 s, "
        "then GET_INFO is answered",
        "§3.3, §7.2",
    ),
    "lidar.line_rate": (
        "no faster than the line: every reply takes at least its bytes' wire time after the "
        "request, and no stream delivers more bytes than the line carries since its request",
        "§1, §13",
    ),
    "lidar.reply_latency": (
        "request → last reply byte, minus the wire time: ≤ 500 ms (SDK connect-time timeout)",
        "§7.3",
    ),
}

_CHECK = (
    "check the port, the baud rate (115200 for an A2M8), the USB adapter cable and the 5 V supply"
)
SILENT = f"no reply to GET_INFO within 1 s: {_CHECK}"
STOPPED = f"the device stopped answering (GET_HEALTH too): {_CHECK}"


@dataclass(slots=True)
class LidarContext(Context):
    """What the lidar probes learn on the way (identity, mode table) and measure (timings)."""

    info: DeviceInfo | None = None
    sample_rate: SampleRate | None = None
    modes: list[ScanMode] = field(default_factory=list)
    typical: ScanMode | None = None
    legacy: bool = False  # no GET_LIDAR_CONF: Standard via SCAN, Express via working mode 0
    line_shares: list[tuple[str, float]] = field(default_factory=list)  # stream, share used
    unsettled: list[str] = field(default_factory=list)  # STOPs after which the line kept busy
    scan_rate_hz: float | None = None


# -- single responses -----------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Reply:
    """A single response as it arrived: `start` is where `A5 5A` was found (-1: nowhere)."""

    capture: Capture
    start: int
    length: int = 0
    send_mode: int = 0
    data_type: int = -1
    payload: bytes = b""
    trailing: int = 0

    @property
    def found(self) -> bool:
        return self.start >= 0

    @property
    def complete(self) -> bool:
        return self.found and len(self.payload) == self.length

    def elapsed(self) -> float | None:
        t = self.capture.arrival(self.start + 7 + self.length) if self.complete else None
        return None if t is None else t - self.capture.t_write


def parse_reply(cap: Capture) -> Reply:
    """The first descriptor in `cap` and what follows it (bytes before it are not judged: a
    device left streaming by an earlier host answers after its in-flight bytes, as §2.2 says)."""
    data = cap.data
    j = data.find(b"\xa5\x5a")
    if j < 0 or len(data) < j + 7:
        return Reply(cap, -1)
    word, dtype = struct.unpack_from("<IB", data, j + 2)
    length = word & 0x3FFFFFFF
    end = j + 7 + length
    payload = data[j + 7 : end]
    return Reply(cap, j, length, word >> 30, dtype, payload, max(0, len(data) - end))


def _reply_done(buf: bytes) -> bool:
    j = buf.find(b"\xa5\x5a")
    if j < 0 or len(buf) < j + 7:
        return False
    length = struct.unpack_from("<I", buf, j + 2)[0] & 0x3FFFFFFF
    return length > _MAX_SINGLE or len(buf) >= j + 7 + length


def _hex(data: bytes, limit: int = 16) -> str:
    text = data[:limit].hex(" ").upper()
    return text + (" …" if len(data) > limit else "")


def expected_descriptor(length: int, data_type: int) -> str:
    return _hex(encode_descriptor(length, 0, data_type))


def framing_problems(r: Reply, data_type: int, length: int | None, what: str) -> list[str]:
    """Why `r` is not the single response `what` should get (empty: it is)."""
    data = r.capture.data
    if not data:
        timeout = r.capture.t_end - r.capture.t_write
        return [f"no reply to {what} within {timeout:.1f} s"]
    if not r.found:
        return [f"{len(data)} bytes but no descriptor A5 5A: {_hex(data)}"]
    out = []
    if r.send_mode != 0:
        out.append(f"send mode {r.send_mode} (expected 0, single response)")
    if r.data_type != data_type:
        out.append(f"descriptor type 0x{r.data_type:02X} (expected 0x{data_type:02X})")
    if length is not None and r.length != length:
        out.append(f"descriptor length {r.length} (expected {length})")
    if len(r.payload) < r.length:
        out.append(f"{len(r.payload)} of the {r.length} announced bytes arrived")
    if r.trailing:
        out.append(f"{r.trailing} bytes after the reply")
    return out


def _ask(
    ctx: LidarContext, request: bytes, what: str, timeout: float = REPLY_TIMEOUT
) -> Generator[Exchange, Capture, Reply]:
    cap = yield Exchange(request, timeout=timeout, done=_reply_done, grace=GRACE)
    reply = parse_reply(cap)
    elapsed = reply.elapsed()
    if elapsed is not None:
        ctx.replies.append((what, 7 + reply.length, elapsed))
    return reply


def _conf(
    ctx: LidarContext, conf_type: int, mode_id: int | None, timeout: float = REPLY_TIMEOUT
) -> Generator[Exchange, Capture, tuple[bytes | None, list[str], Reply]]:
    """(value, problems, reply) of one GET_LIDAR_CONF query."""
    what = f"GET_LIDAR_CONF 0x{conf_type:02X}" + ("" if mode_id is None else f" mode {mode_id}")
    reply = yield from _ask(ctx, encode_lidar_conf(conf_type, mode_id), what, timeout)
    problems = framing_problems(reply, AnswerType.LIDAR_CONF, None, what)
    if reply.complete and reply.length < 4:
        problems.append(f"{what}: {reply.length} bytes, no room for the type echo")
    if problems or reply.length < 4:
        return None, problems, reply
    echo = struct.unpack_from("<I", reply.payload)[0]
    if echo != conf_type:
        return None, [f"{what}: echoed type 0x{echo:02X}"], reply
    return reply.payload[4:], [], reply


def _settle(
    ctx: LidarContext, what: str, streamed: Capture | None = None
) -> Generator[Exchange, Capture, Capture]:
    """STOP what is streaming and read its tail until the line is quiet (`probe.settle`, judged
    on the pauses of what `streamed`); a line still busy after `SETTLE_LIMIT` s is a device that
    did not stop, a `lidar.stop` failure."""
    gap = 0.0 if streamed is None else streamed.longest_gap()
    ex = settle(encode_request(Command.STOP), ctx.byte_time, SETTLE_LIMIT, gap)
    cap = yield ex
    if not settled(cap, ex):
        note = f"{what}: still talking, {len(cap.data)} bytes in the {SETTLE_LIMIT:g} s after STOP"
        ctx.unsettled.append(note)
        stop = ctx.results.get("lidar.stop")
        if stop is not None:  # judged already: a later STOP fails it too
            detail = "; ".join(filter(None, [stop.detail if not stop.passed else "", note]))
            ctx.record("lidar.stop", False, stop.measured, stop.expected, detail)
    return cap


# -- the queries probe ----------------------------------------------------------------------
def _queries(ctx: LidarContext) -> Generator[Exchange, Capture, None]:
    heard = yield Exchange(timeout=0.1)  # a stream left running by a host: how it arrives
    yield from _settle(ctx, "at the start", heard)
    r = yield from _ask(ctx, encode_request(Command.GET_INFO), "GET_INFO")
    if not r.capture.data:
        ctx.record("lidar.get_info", False, "no reply", _INFO_EXPECTED, SILENT)
        ctx.abort(SILENT)
        return
    if not r.found:
        reason = (
            f"{len(r.capture.data)} bytes of garbage and no descriptor in reply to GET_INFO: "
            f"check the baud rate (115200 for an A2M8) and the port"
        )
        ctx.record(
            "lidar.get_info", False, f"garbage: {_hex(r.capture.data)}", _INFO_EXPECTED, reason
        )
        ctx.abort(reason)
        return
    _judge_info(ctx, r)
    r = yield from _ask(ctx, encode_request(Command.GET_HEALTH), "GET_HEALTH")
    _judge_health(ctx, r)
    yield from _mode_table(ctx)
    yield from _samplerate(ctx)
    r = yield from _ask(ctx, encode_request(Command.GET_ACC_BOARD_FLAG, bytes(4)), "ACC_BOARD")
    problems = framing_problems(r, AnswerType.ACC_BOARD_FLAG, 4, "GET_ACC_BOARD_FLAG")
    measured = "no reply"
    if r.complete and r.length == 4:
        flags = struct.unpack("<I", r.payload)[0]
        measured = f"flags 0x{flags:08X}"
        if not flags & 1:
            problems.append("bit 0 clear: no PWM motor control (an A1-style adapter uses DTR)")
    expected = f"{expected_descriptor(4, AnswerType.ACC_BOARD_FLAG)} + 4 bytes, bit 0 set"
    ctx.record("lidar.get_acc_board_flag", not problems, measured, expected, "; ".join(problems))


_INFO_EXPECTED = f"{expected_descriptor(20, AnswerType.DEVINFO)} + 20 bytes, model A2 (0x2_)"


def _judge_info(ctx: LidarContext, r: Reply) -> None:
    problems = framing_problems(r, AnswerType.DEVINFO, 20, "GET_INFO")
    measured = f"{len(r.payload)} bytes: {_hex(r.payload)}"
    if r.complete and r.length == 20:
        info = DeviceInfo.from_bytes(r.payload)
        ctx.info = info
        fw = f"{info.firmware_major}.{info.firmware_minor:02d}"
        ctx.identity.update(
            model=f"0x{info.model:02X} ({info.model_name})",
            firmware=fw,
            hardware=info.hardware,
            serial=info.serial_hex,
        )
        measured = f"{info.model_name} (0x{info.model:02X}), fw {fw}, HW {info.hardware}"
        if info.model >> 4 != 2:
            problems.append(f"model 0x{info.model:02X} is not an A2 (model >> 4 must be 2)")
    ctx.record("lidar.get_info", not problems, measured, _INFO_EXPECTED, "; ".join(problems))


def _judge_health(ctx: LidarContext, r: Reply) -> None:
    problems = framing_problems(r, AnswerType.DEVHEALTH, 3, "GET_HEALTH")
    measured = "no reply" if not r.capture.data else f"{_hex(r.capture.data)}"
    if r.complete and r.length == 3:
        health = Health.from_bytes(r.payload)
        measured = f"{health.status_name}, code 0x{health.error_code:04X}"
        if health.status != 0:
            problems.append(f"status {health.status} ({health.status_name})")
    expected = f"{expected_descriptor(3, AnswerType.DEVHEALTH)} + 3 bytes, status 0 (Good)"
    ctx.record("lidar.get_health", not problems, measured, expected, "; ".join(problems))


def _mode_table(ctx: LidarContext) -> Generator[Exchange, Capture, None]:
    """GET_LIDAR_CONF: count, typical, and four queries per mode (or the legacy table)."""
    names = ("lidar.conf.mode_count", "lidar.conf.typical_mode", "lidar.conf.mode_table")
    fw = ctx.info.firmware if ctx.info is not None else None
    old = fw is not None and fw < (1, 24)
    value, problems, reply = yield from _conf(
        ctx, ConfType.SCAN_MODE_COUNT, None, 0.5 if old else REPLY_TIMEOUT
    )
    if old and not reply.capture.data:
        ctx.legacy = True
        note = f"no answer (fw {fw[0]}.{fw[1]:02d} < 1.24)"  # type: ignore[index]
        for name in names:
            ctx.record(name, True, note, "no answer before fw 1.24")
        return
    count = struct.unpack("<H", value)[0] if value is not None and len(value) == 2 else None
    if value is not None and count is None:
        problems.append(f"count of {len(value)} bytes (expected u16)")
    expected = "type echo 70 00 00 00 + u16 count ≥ 1"
    if count == 0:
        problems.append("no scan modes")
    ctx.record(names[0], not problems, f"{count} modes", expected, "; ".join(problems))
    if not count:
        ctx.legacy = True  # fall back to the legacy table so the modes still get streamed
        for name in names[1:]:
            ctx.record(name, False, "not measured", "-", "needs the mode count (0x70)")
        return
    typical_value, typical_problems, _ = yield from _conf(ctx, ConfType.SCAN_MODE_TYPICAL, None)
    modes, table_problems = [], []
    for mode_id in range(count):
        mode, mode_problems = yield from _one_mode(ctx, mode_id)
        table_problems += mode_problems
        if mode is not None:
            modes.append(mode)
    names_seen = Counter(m.name for m in modes)
    table_problems += [f"name {n!r} used {k} times" for n, k in names_seen.items() if k > 1]
    ctx.modes = modes
    measured = f"{len(modes)} modes: " + ", ".join(
        f"{m.id} {m.name} 0x{m.answer_type:02X} {m.us_per_sample:g} µs {m.max_distance_m:g} m"
        for m in modes
    )
    ctx.record(
        names[2], not table_problems, measured, CHECKS[names[2]][0], "; ".join(table_problems)
    )
    typical = None
    if typical_value is not None and len(typical_value) == 2:
        typical_id = struct.unpack("<H", typical_value)[0]
        typical = next((m for m in modes if m.id == typical_id), None)
        if typical is None:
            typical_problems.append(f"typical id {typical_id} is not a mode of the table")
    elif typical_value is not None:
        typical_problems.append(f"{len(typical_value)} value bytes (expected u16)")
    ctx.typical = typical
    measured = "-" if typical is None else f"{typical.id} ({typical.name})"
    ok = not typical_problems and typical is not None
    ctx.record(names[1], ok, measured, "u16 id of the mode table", "; ".join(typical_problems))


def _one_mode(
    ctx: LidarContext, mode_id: int
) -> Generator[Exchange, Capture, tuple[ScanMode | None, list[str]]]:
    values: dict[int, bytes] = {}
    problems: list[str] = []
    sizes = {
        ConfType.SCAN_MODE_US_PER_SAMPLE: 4,
        ConfType.SCAN_MODE_MAX_DISTANCE: 4,
        ConfType.SCAN_MODE_ANS_TYPE: 1,
        ConfType.SCAN_MODE_NAME: None,
    }
    for conf_type, size in sizes.items():
        value, p, _ = yield from _conf(ctx, conf_type, mode_id)
        if value is not None and size is not None and len(value) != size:
            p.append(f"0x{conf_type:02X} mode {mode_id}: {len(value)} bytes (expected {size})")
        if p:
            problems += p
        else:
            values[conf_type] = value  # type: ignore[assignment]
    if len(values) < len(sizes):
        return None, problems
    us = struct.unpack("<I", values[ConfType.SCAN_MODE_US_PER_SAMPLE])[0] / 256.0
    dist = struct.unpack("<I", values[ConfType.SCAN_MODE_MAX_DISTANCE])[0] / 256.0
    answer = values[ConfType.SCAN_MODE_ANS_TYPE][0]
    raw_name = values[ConfType.SCAN_MODE_NAME]
    name = raw_name.split(b"\0", 1)[0].decode("ascii", "replace")
    prefix = f"mode {mode_id}"
    if answer not in RECORD_LEN:
        problems.append(f"{prefix}: answer type 0x{answer:02X} is not 0x81/0x82/0x84")
    if us <= 0 or dist <= 0:
        problems.append(f"{prefix}: {us:g} µs per sample, {dist:g} m (both must be > 0)")
    if not raw_name.endswith(b"\0") or not name or not name.isprintable() or len(raw_name) > 64:
        problems.append(f"{prefix}: name {raw_name!r} is not a NUL-terminated ASCII name")
    if problems:
        return None, problems
    return ScanMode(mode_id, name, us, dist, answer), []


def _samplerate(ctx: LidarContext) -> Generator[Exchange, Capture, None]:
    fw = ctx.info.firmware if ctx.info is not None else None
    expected = f"{expected_descriptor(4, AnswerType.SAMPLE_RATE)} + 4 bytes, = mode table"
    if fw is not None and fw < (1, 17):
        r = yield from _ask(ctx, encode_request(Command.GET_SAMPLERATE), "GET_SAMPLERATE", 0.5)
        ok = not r.capture.data
        ctx.record("lidar.get_samplerate", ok, f"{len(r.capture.data)} bytes", "no answer < 1.17")
        return
    r = yield from _ask(ctx, encode_request(Command.GET_SAMPLERATE), "GET_SAMPLERATE")
    problems = framing_problems(r, AnswerType.SAMPLE_RATE, 4, "GET_SAMPLERATE")
    measured = "no reply"
    if r.complete and r.length == 4:
        rate = SampleRate.from_bytes(r.payload)
        ctx.sample_rate = rate
        measured = f"Tstd {rate.t_standard_us} µs, Texp {rate.t_express_us} µs"
        if min(rate.t_standard_us, rate.t_express_us) <= 0:
            problems.append("a sample period of 0 µs")
        for value, answer, label in (
            (rate.t_standard_us, AnswerType.MEASUREMENT, "Tstd"),
            (rate.t_express_us, AnswerType.CAPSULED, "Texp"),
        ):
            mode = next((m for m in ctx.modes if m.answer_type == answer), None)
            if mode is not None and round(mode.us_per_sample) != value:
                problems.append(
                    f"{label} {value} µs but mode {mode.name} says {mode.us_per_sample:g}"
                )
    ctx.record("lidar.get_samplerate", not problems, measured, expected, "; ".join(problems))
    if ctx.legacy and ctx.sample_rate is not None:
        ctx.modes = [
            ScanMode(0, "Standard", ctx.sample_rate.t_standard_us, 16.0, AnswerType.MEASUREMENT),
            ScanMode(1, "Express", ctx.sample_rate.t_express_us, 16.0, AnswerType.CAPSULED),
        ]
        ctx.typical = ctx.modes[1]  # what the SDK uses on legacy firmware (§8 variants)


# -- streams --------------------------------------------------------------------------------
def slug(name: str) -> str:
    """The check-name form of a mode name: `Sensitivity` → `sensitivity`."""
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_") or "unnamed"


def _scanned(ctx: LidarContext) -> list[ScanMode]:
    """Modes to stream: the typical first (it carries the spin-up), then the others by id;
    `quick`: the typical and the standard (0x81) mode only."""
    if not ctx.modes:
        return []
    first = ctx.typical or ctx.modes[0]
    rest = [m for m in ctx.modes if m.id != first.id]
    if ctx.quick:
        rest = [m for m in rest if m.answer_type == AnswerType.MEASUREMENT][:1]
    return [first, *rest]


def _mode_names(ctx: LidarContext) -> list[str]:
    modes = _scanned(ctx)
    if modes:
        return [slug(m.name) for m in modes]
    return ["sensitivity", "standard"] if ctx.quick else list(_REFERENCE_MODES)


def _scan_request(ctx: LidarContext, mode: ScanMode) -> bytes:
    if mode.answer_type == AnswerType.MEASUREMENT:
        return encode_request(Command.SCAN)
    return encode_express_scan(0 if ctx.legacy else mode.id)


def _descriptor_at(buf: bytes, expected: bytes = b"") -> int:
    """Where a stream's descriptor starts (-1: nowhere): the `expected` one where it came, else
    the first `A5 5A`. The tail of a previous stream still in flight may hold an `A5 5A` by
    chance, which must not be taken for this stream's start."""
    j = buf.find(expected) if expected else -1
    return j if j >= 0 else buf.find(b"\xa5\x5a")


def _after_descriptor(buf: bytes, expected: bytes = b"") -> int:
    """Bytes after the stream's descriptor (-1: no descriptor yet)."""
    j = _descriptor_at(buf, expected)
    return -1 if j < 0 else len(buf) - j - 7


def _data_after(n: int, expected: bytes) -> Callable[[bytes], bool]:
    """Done once `n` data bytes followed the `expected` descriptor (a device that answers with
    another descriptor runs to the timeout, and its stream is then judged on what came)."""
    return lambda buf: expected in buf and _after_descriptor(buf, expected) >= n


@dataclass(slots=True)
class StreamResult:
    """A decoded stream: from its descriptor on, every byte decoded or counted in `rejected`."""

    descriptor: bytes = b""
    data_bytes: int = 0  # after the descriptor
    rejected: Counter = field(default_factory=Counter)
    nodes: int = 0
    scans: list[Scan] = field(default_factory=list)
    window: list[Scan] = field(default_factory=list)  # revolutions begun in the steady window
    counts: list[tuple[float, int]] = field(default_factory=list)  # (arrival, nodes) in window
    line_share: float = 0.0  # most of the line used since the request (see `line_share`)

    def rates(self) -> tuple[float, float, int] | None:
        """(samples/s, revolutions/s, median samples per revolution) of the steady window.

        The samples per revolution come from the device's own revolution flags, exact whatever
        the host's timing; the time base is the upper envelope of the node count's arrivals.
        """
        rate = envelope_rate(self.counts)
        if len(self.window) < MIN_REVOLUTIONS or rate is None or rate <= 0:
            return None
        per_rev = int(statistics.median(len(s.t) for s in self.window))
        return rate, rate / per_rev, per_rev


def analyze_stream(
    caps: list[Capture], byte_time: float, t_window: float, expected: bytes = b""
) -> StreamResult:
    """Decode the captures of one stream with the project's decoder (from the descriptor on:
    stale bytes before it were on the line before the request; `caps[0]` is the request's).

    The descriptor is the `expected` one where it came, else the first `A5 5A`: the tail of a
    previous stream still in flight may hold an `A5 5A` by chance, which must not be taken for
    this stream's start (its bytes, already queued, would look faster than the line)."""
    res = StreamResult()
    chunks = [c for cap in caps for c in cap.chunks]
    data = b"".join(c for _, c in chunks)
    skip = _descriptor_at(data, expected)
    if skip < 0:
        return res
    res.descriptor = data[skip : skip + 7]
    res.data_bytes = max(0, len(data) - skip - 7)
    decoder = Decoder(byte_time=byte_time)
    assembler = ScanAssembler()
    sizes = []
    for t, chunk in chunks:
        if skip >= len(chunk):
            skip -= len(chunk)
            continue
        chunk, skip = chunk[skip:], 0
        sizes.append((t, len(chunk)))
        before = res.nodes
        for ev in decoder.feed(chunk, t):
            if isinstance(ev, Nodes):
                res.nodes += len(ev)
                res.scans += assembler.push(ev)
            elif not isinstance(ev, Descriptor):
                res.rejected["single response in the stream"] += 1
        if res.nodes > before and t >= t_window:
            res.counts.append((t, res.nodes))
    res.rejected.update(decoder.rejected)
    res.line_share = line_share(caps[0].t_write, sizes, byte_time)
    res.window = [s for s in res.scans if len(s.t) and s.t[0] >= t_window]
    return res


def _stream(
    ctx: LidarContext, request: bytes, answer_type: int, start_timeout: float, window: float
) -> Generator[Exchange, Capture, tuple[StreamResult, float]]:
    """Start a stream, measure `window` s of it once data flows, STOP and drain; the result and
    how long the data took to start (inf: it never did)."""
    record = RECORD_LEN.get(answer_type, NODE_LEN)
    expected = encode_stream_descriptor(answer_type)
    start = yield Exchange(request, timeout=start_timeout, done=_data_after(2 * record, expected))
    caps = [start]
    t_window = start.t_end
    first = (
        start.arrival(_descriptor_at(start.data, expected) + 8)
        if _after_descriptor(start.data, expected) > 0
        else None
    )
    if first is not None:
        caps.append((yield Exchange(timeout=window, flush=False)))
    caps.append((yield from _settle(ctx, f"stream {_hex(request)}", caps[-1])))
    waited = float("inf") if first is None else first - start.t_write
    res = analyze_stream(caps, ctx.byte_time, t_window, expected)
    if res.descriptor:
        ctx.line_shares.append((_hex(request), res.line_share))
    return res, waited


def _stream_problems(res: StreamResult, answer_type: int, waited: float, timeout: float) -> list:
    expected = encode_stream_descriptor(answer_type)
    if not res.descriptor:
        return [f"no descriptor within {timeout:g} s"]
    out = []
    if res.descriptor != expected:
        out.append(f"descriptor {_hex(res.descriptor)} (expected {_hex(expected)})")
    if waited == float("inf"):
        out.append(f"descriptor but no data within {timeout:g} s")
    if res.rejected:
        out.append("rejected bytes: " + ", ".join(f"{k} {v}" for k, v in res.rejected.items()))
    if len(res.scans) < MIN_REVOLUTIONS and waited != float("inf"):
        out.append(f"{len(res.scans)} whole revolutions (at least {MIN_REVOLUTIONS})")
    return out


def _scans(ctx: LidarContext) -> Generator[Exchange, Capture, None]:
    yield Exchange(encode_motor_pwm(DEFAULT_MOTOR_PWM), timeout=0.05)
    window = QUICK_WINDOW if ctx.quick else WINDOW
    for k, mode in enumerate(_scanned(ctx)):
        timeout = SPIN_UP_TIMEOUT if k == 0 else START_TIMEOUT
        req = _scan_request(ctx, mode)
        res, waited = yield from _stream(ctx, req, mode.answer_type, timeout, window)
        problems = _stream_problems(res, mode.answer_type, waited, timeout)
        rates = res.rates()
        rejected = sum(res.rejected.values())
        measured = f"{len(res.scans)} revolutions, {rejected} bytes rejected"
        if rates is not None:
            measured += f", {rates[2]} samples/rev"
        expected = f"{_hex(encode_stream_descriptor(mode.answer_type))}, no failure"
        ctx.record(
            f"lidar.scan.{slug(mode.name)}", not problems, measured, expected, "; ".join(problems)
        )
        _judge_sample_rate(ctx, mode, rates)
        if k == 0:
            _judge_scan_rate(ctx, rates)
    if ctx.quick:
        return
    res, waited = yield from _stream(
        ctx, encode_request(Command.FORCE_SCAN), AnswerType.MEASUREMENT, START_TIMEOUT, 0.3
    )
    problems = _stream_problems(res, AnswerType.MEASUREMENT, waited, START_TIMEOUT)
    problems = [p for p in problems if "whole revolutions" not in p]  # 0.3 s: nodes suffice
    if not res.nodes and not problems:
        problems.append("no nodes")
    measured = f"{res.nodes} nodes, {sum(res.rejected.values())} bytes rejected"
    expected = f"{_hex(encode_stream_descriptor(AnswerType.MEASUREMENT))}, nodes, no failure"
    ctx.record("lidar.force_scan", not problems, measured, expected, "; ".join(problems))


def _judge_sample_rate(ctx: LidarContext, mode: ScanMode, rates) -> None:
    advertised = 1e6 / mode.us_per_sample
    expected = f"{advertised:.0f}/s ± {SAMPLE_RATE_TOL:.0%} ({mode.us_per_sample:g} µs)"
    name = f"lidar.sample_rate.{slug(mode.name)}"
    if rates is None:
        ctx.record(name, False, "not measured", expected, "fewer than two whole revolutions")
        return
    error = rates[0] / advertised - 1.0
    measured = f"{rates[0]:.0f}/s ({error:+.1%})"
    ctx.record(name, abs(error) <= SAMPLE_RATE_TOL, measured, expected)


def _judge_scan_rate(ctx: LidarContext, rates) -> None:
    expected = f"{SCAN_RATE_HZ:g} Hz ± {SCAN_RATE_TOL:.0%} at PWM {DEFAULT_MOTOR_PWM}"
    if rates is None:
        ctx.record("lidar.scan_rate", False, "not measured", expected, "no whole revolutions")
        return
    ctx.scan_rate_hz = rates[1]
    ok = abs(rates[1] / SCAN_RATE_HZ - 1.0) <= SCAN_RATE_TOL
    ctx.record("lidar.scan_rate", ok, f"{rates[1]:.2f} Hz", expected)


# -- STOP, interruption, motor, RESET -------------------------------------------------------
def _running_stream(ctx: LidarContext) -> Generator[Exchange, Capture, bool]:
    """Start the typical mode and wait until its data flows; False if it never did."""
    mode = ctx.typical or (ctx.modes[0] if ctx.modes else None)
    if mode is None:
        return False
    record = RECORD_LEN.get(mode.answer_type, NODE_LEN)
    expected = encode_stream_descriptor(mode.answer_type)
    cap = yield Exchange(
        _scan_request(ctx, mode), timeout=START_TIMEOUT, done=_data_after(2 * record, expected)
    )
    return _after_descriptor(cap.data, expected) >= 2 * record


def _stop(ctx: LidarContext) -> Generator[Exchange, Capture, None]:
    expected = f"last byte ≤ {STOP_LIMIT * 1000:.0f} ms after STOP, then silence"
    if not (yield from _running_stream(ctx)):
        ctx.record("lidar.stop", False, "no stream", expected, "could not start a stream to stop")
    else:
        yield Exchange(timeout=0.2, flush=False)
        cap = yield Exchange(encode_request(Command.STOP), timeout=SETTLE_LIMIT, flush=False)
        last = cap.last_arrival()
        after = 0.0 if last is None else last - cap.t_write
        measured = f"{len(cap.data)} bytes in flight, last {after * 1000:.0f} ms after STOP"
        went_on = f"the stream went on: {len(cap.data)} bytes in {SETTLE_LIMIT:g} s after STOP"
        problems = ([] if after <= STOP_LIMIT else [went_on]) + ctx.unsettled
        ctx.record("lidar.stop", not problems, measured, expected, "; ".join(problems))
    expected = "the health reply, then silence"
    if not (yield from _running_stream(ctx)):
        ctx.record("lidar.request_ends_scan", False, "no stream", expected, "no stream to end")
        return
    health = encode_descriptor(3, 0, AnswerType.DEVHEALTH)

    def answered(buf: bytes) -> bool:
        j = buf.find(health)
        return j >= 0 and len(buf) >= j + 10

    cap = yield Exchange(encode_request(Command.GET_HEALTH), timeout=1.5, done=answered, grace=0.3)
    data = cap.data
    j = data.find(health)
    if j < 0:
        measured, ok, detail = f"{len(data)} bytes, no health reply", False, "GET_HEALTH unanswered"
    else:
        after = len(data) - j - 10
        measured, ok = f"reply, then {after} bytes in 0.3 s", after == 0
        detail = "" if ok else "the scan went on after the GET_HEALTH reply"
    ctx.record("lidar.request_ends_scan", ok, measured, expected, detail)
    yield from _settle(ctx, "after GET_HEALTH ended a scan")


def _motor(ctx: LidarContext) -> Generator[Exchange, Capture, None]:
    expected = CHECKS["lidar.motor_control"][0]
    mode = ctx.typical or (ctx.modes[0] if ctx.modes else None)
    if mode is None or ctx.scan_rate_hz is None:
        ctx.record("lidar.motor_control", False, "not measured", expected, "no rotation at PWM 660")
        return
    yield Exchange(encode_motor_pwm(LOW_PWM), timeout=0.05)
    res, _ = yield from _stream(
        ctx, _scan_request(ctx, mode), mode.answer_type, SPIN_UP_TIMEOUT, QUICK_WINDOW
    )
    rates = res.rates()
    low = None if rates is None else rates[1]
    yield Exchange(encode_motor_pwm(0), timeout=0.05)
    cap = yield Exchange(_scan_request(ctx, mode), timeout=1.2)
    last = cap.last_arrival()
    data_after = _after_descriptor(cap.data, encode_stream_descriptor(mode.answer_type))
    quiet = cap.t_end - (cap.t_write if last is None else last)
    yield from _settle(ctx, f"PWM 0, {_hex(_scan_request(ctx, mode))}")
    yield Exchange(encode_motor_pwm(DEFAULT_MOTOR_PWM), timeout=0.05)
    problems = []
    if low is None:
        problems.append(f"no whole revolutions at PWM {LOW_PWM}")
    elif low > 0.92 * ctx.scan_rate_hz:
        problems.append(f"PWM {LOW_PWM} did not slow the rotation")
    if data_after > 0 and quiet < 0.5:
        problems.append(f"PWM 0: {data_after} bytes of data, still flowing after 0.7 s")
    low_text = "-" if low is None else f"{low:.2f} Hz"
    measured = (
        f"PWM {LOW_PWM}: {low_text} (660: {ctx.scan_rate_hz:.2f} Hz); "
        f"PWM 0: {max(0, data_after)} data bytes"
    )
    ctx.record("lidar.motor_control", not problems, measured, expected, "; ".join(problems))


def _reset(ctx: LidarContext) -> Generator[Exchange, Capture, None]:
    expected = "banner `RP LIDAR System.…` (3 lines) ≤ 2.5 s, then GET_INFO"
    cap = yield Exchange(
        encode_request(Command.RESET),
        timeout=BANNER_TIMEOUT,
        done=lambda buf: buf.count(b"\r\n") >= 3,
        grace=0.05,
    )
    data = cap.data
    problems = []
    start = data.find(b"RP LIDAR")
    if start < 0:
        problems.append(f"no banner ({len(data)} bytes: {_hex(data)})")
    elif b"\xa5\x5a" in data:
        problems.append("a descriptor in the banner")
    text = data[max(start, 0) :].decode("ascii", "replace").strip()
    t = cap.arrival(len(data))
    when = "-" if t is None else f"{t - cap.t_write:.2f} s"
    r = yield from _ask(ctx, encode_request(Command.GET_INFO), "GET_INFO after RESET")
    problems += [
        f"after RESET: {p}" for p in framing_problems(r, AnswerType.DEVINFO, 20, "GET_INFO")
    ]
    measured = f"after {when}: {' / '.join(text.splitlines())}" if start >= 0 else "no banner"
    ctx.record("lidar.reset", not problems, measured, expected, "; ".join(problems))


# -- over everything captured ---------------------------------------------------------------
def _timing(ctx: LidarContext) -> Generator[Exchange, Capture, None]:
    problems, fastest = too_fast(ctx)
    problems = problems[:3] + [
        f"stream {what}: {share:.0%} of the line since its request"
        for what, share in ctx.line_shares
        if share > LINE_TOL
    ]
    peak = max((share for _, share in ctx.line_shares), default=0.0)
    measured = f"fastest reply {fastest}; streams ≤ {peak:.0%} of the line"
    expected = CHECKS["lidar.line_rate"][0]
    ctx.record("lidar.line_rate", not problems, measured, expected, "; ".join(problems))
    record_latency(ctx, "lidar.reply_latency", LATENCY_LIMIT)
    return
    yield  # a probe with no exchange of its own


def _cleanup(ctx: LidarContext) -> Generator[Exchange, Capture, None]:
    yield Exchange(encode_request(Command.STOP), timeout=0.02)
    yield Exchange(encode_motor_pwm(0), timeout=0.02)


PING = Exchange(encode_request(Command.GET_HEALTH), timeout=REPLY_TIMEOUT, done=_reply_done)
PROBES: tuple[Probe, ...] = (
    Probe(
        fixed(
            "lidar.get_info",
            "lidar.get_health",
            "lidar.conf.mode_count",
            "lidar.conf.typical_mode",
            "lidar.conf.mode_table",
            "lidar.get_samplerate",
            "lidar.get_acc_board_flag",
        ),
        _queries,
    ),
    Probe(
        lambda ctx: [
            *(f"lidar.scan.{m}" for m in _mode_names(ctx)),
            *(f"lidar.sample_rate.{m}" for m in _mode_names(ctx)),
            "lidar.scan_rate",
            *(() if ctx.quick else ("lidar.force_scan",)),
        ],
        _scans,
    ),
    Probe(fixed("lidar.stop", "lidar.request_ends_scan"), _stop),
    Probe(fixed("lidar.motor_control"), _motor),
    Probe(fixed("lidar.reset"), _reset),
    Probe(fixed("lidar.line_rate", "lidar.reply_latency"), _timing),
    Probe(fixed(), _cleanup, always=True),
)
