"""MD49 conformance: the probes behind `dcl-hil conformance md49` (md49-emg49-can.md §2, §3, §10).

Every command of the set: each GET must answer exactly its `REPLY_LENGTH` bytes (the only framing
MD49 replies have) with a plausible value, each SET must answer nothing and, where a register
reads it back, take effect. Then the encoders must count at the rate the regulator promises in
both directions, and the 2 s serial watchdog must stop the motors (and not when disabled).

The wheels turn: run it with the robot on blocks. The run leaves the board in its power-up
state (mode 0, acceleration 5, regulator and timeout on, speeds at stop).
"""

from __future__ import annotations

import statistics
from collections.abc import Generator
from dataclasses import dataclass

from dcl_hil.conformance.probe import (
    Capture,
    Context,
    Exchange,
    Probe,
    fixed,
    record_latency,
    too_fast,
)
from dcl_hil.drivers.encoder import md49_protocol as p

REF = "md49-emg49-can.md"
BAUDRATE = 38400
REPLY_TIMEOUT = 0.25  # s (the host driver reads with 50 ms; the board turns round in ≈ 1 ms)
GRACE = 0.02  # s listened after a complete reply, for bytes that should not be there
SET_LISTEN = 0.05  # s listened after a SET, which must get no reply
LATENCY_LIMIT = 0.05  # s: the driver's read timeout (§3.2)
TEST_SPEED = 30  # mode-1 units (≈ 29 rpm at the output shaft with the regulator on)
RATE_TOL = 0.25
SETTLE = 0.3  # s for the ramp (accel 10: 3 steps of 16 ms) and the regulator
COUNT_SPAN, QUICK_COUNT_SPAN = 0.5, 0.3
WATCHDOG, WATCHDOG_TOL = 2.0, 0.3
SILENCE = 2.6  # s without a command
MAX_COUNT_RATE = 2336.0  # counts/s at the EMG49's 143 rpm no-load speed (§1)

_GETS = tuple(p.REPLY_LENGTH)
_SETS = tuple(c for c in p.Command if c not in p.REPLY_LENGTH)


def _name(command: p.Command) -> str:
    return f"md49.{command.name.lower()}"


_GET_NOTES = {
    p.Command.GET_ENCODERS: "; agrees with GET ENCODER 1/2",
    p.Command.GET_VOLTS: "; 16 < V ≤ 30 (the board's limits)",
    p.Command.GET_VERSION: "; ≥ 1",
    p.Command.GET_ACCELERATION: "; 1..10",
    p.Command.GET_MODE: "; 0..3",
    p.Command.GET_VI: "; volts = GET VOLTS",
    p.Command.GET_ERROR: "; 0x00 (no error bit)",
}
_SET_NOTES = {
    p.Command.SET_SPEED_1: "; GET SPEED 1 reads it back",
    p.Command.SET_SPEED_2_TURN: "; GET SPEED 2 reads it back",
    p.Command.SET_ACCELERATION: "; GET ACCELERATION reads it back",
    p.Command.SET_MODE: "; GET MODE reads it back",
    p.Command.RESET_ENCODERS: "; both counters read ≈ 0 after",
}

CHECKS: dict[str, tuple[str, str]] = {
    **{
        _name(c): (
            f"`00 {c:02X}` → exactly {n} byte{'s' if n > 1 else ''}{_GET_NOTES.get(c, '')}",
            "§2.2, §2.5" if c is p.Command.GET_ERROR else "§2.2",
        )
        for c, n in p.REPLY_LENGTH.items()
    },
    **{
        _name(c): (
            f"`00 {c:02X}`{' + data' if c in p.WITH_DATA else ''} → no reply"
            f"{_SET_NOTES.get(c, '')}",
            "§2.2, §2.3",
        )
        for c in _SETS
    },
    "md49.encoder_counting": (
        f"mode 1, speeds ±{TEST_SPEED}: both counters count at 122 rpm × {TEST_SPEED}/127 "
        f"(regulator on) ± {RATE_TOL:.0%}, and reverse with the command",
        "§1, §2.3, §2.4",
    ),
    "md49.timeout": (
        f"timeout on: the motors stop {WATCHDOG:g} s ± {WATCHDOG_TOL:g} s after the last command",
        "§2.3",
    ),
    "md49.timeout_disabled": (
        f"after DISABLE TIMEOUT the motors keep turning through {SILENCE:g} s without commands",
        "§2.2, §2.3",
    ),
    "md49.line_rate": (
        "every reply takes at least its bytes' wire time after the request (10 bits per byte)",
        "§2.1, §10",
    ),
    "md49.reply_latency": (
        "request → last reply byte, minus the wire time: ≤ 50 ms (the driver's read timeout)",
        "§2.1, §3.2",
    ),
}

_CHECK = (
    "check the 24 V supply (the board is not powered over USB), the TX/RX wiring, the baud "
    "jumper (38400 fitted, 9600 removed) and the port"
)
SILENT = f"no reply to GET VERSION (00 29) within {REPLY_TIMEOUT:g} s: {_CHECK}"
STOPPED = f"the board stopped answering (GET VERSION too): {_CHECK}"


@dataclass(slots=True)
class Md49Context(Context):
    """Figures shared by the MD49 probes."""

    counts_per_rev: int = 980
    volts: int | None = None
    rates: tuple[float, float] | None = None  # |counts/s| of both motors at +TEST_SPEED


def _get(
    ctx: Md49Context, command: p.Command
) -> Generator[Exchange, Capture, tuple[int | tuple[int, ...] | None, str, Capture]]:
    """(value, problem, capture) of one GET: the value only for a reply of exactly its length."""
    n = p.REPLY_LENGTH[command]
    cap = yield Exchange(
        p.encode(command), timeout=REPLY_TIMEOUT, done=lambda b: len(b) >= n, grace=GRACE
    )
    data = cap.data
    if len(data) >= n:
        ctx.replies.append((command.name, n, cap.arrival(n) - cap.t_write))  # type: ignore[operator]
    if len(data) != n:
        what = "no reply" if not data else f"{len(data)} bytes ({data.hex(' ').upper()})"
        return None, f"{what}, expected {n}", cap
    return p.decode_reply(command, data), "", cap


def _set(command: p.Command, data: int | None = None) -> Exchange:
    return Exchange(p.encode(command, data), timeout=SET_LISTEN)


def _silence(cap: Capture) -> str:
    return "" if not cap.data else f"{len(cap.data)} unexpected bytes ({cap.data[:8].hex(' ')})"


def _expected(command: p.Command) -> str:
    return CHECKS[_name(command)][0].split("→ ", 1)[1]


# -- every GET ------------------------------------------------------------------------------
def _queries(ctx: Md49Context) -> Generator[Exchange, Capture, None]:
    C = p.Command
    values: dict[p.Command, object] = {}
    times: dict[p.Command, float] = {}
    for command in (C.GET_VERSION, *(c for c in _GETS if c is not C.GET_VERSION)):
        value, problem, cap = yield from _get(ctx, command)
        if command is C.GET_VERSION and not cap.data:
            ctx.record(_name(command), False, "no reply", _expected(command), SILENT)
            ctx.abort(SILENT)
            return
        values[command], times[command] = value, cap.t_write
        problems = [problem] if problem else []
        if value is not None:
            problems += _value_problems(command, value, values, times)
        measured = "-" if value is None else str(value)
        ctx.record(_name(command), not problems, measured, _expected(command), "; ".join(problems))
    volts = values.get(C.GET_VOLTS)
    ctx.volts = volts if isinstance(volts, int) else None
    ctx.identity.update(version=values.get(C.GET_VERSION), volts=ctx.volts)


def _value_problems(command, value, values, times) -> list[str]:
    C = p.Command
    if command is C.GET_VOLTS and not 16 < value <= 30:
        return [f"{value} V (the board stops below 16 V and locks out above 30 V)"]
    if command is C.GET_VERSION and value < 1:
        return [f"version {value}"]
    if command is C.GET_ACCELERATION and not 1 <= value <= 10:
        return [f"acceleration {value} outside 1..10"]
    if command is C.GET_MODE and value not in (0, 1, 2, 3):
        return [f"mode {value} outside 0..3"]
    if command is C.GET_ERROR and value:
        bits = {0x80: "under 16 V", 0x40: "over 30 V", 0x20: "motor 2 short"}
        bits |= {0x10: "motor 1 short", 0x08: "motor 2 trip", 0x04: "motor 1 trip"}
        named = [text for bit, text in bits.items() if value & bit] or ["unused bits 0/1"]
        return [f"error byte 0x{value:02X}: " + ", ".join(named)]
    volts = values.get(C.GET_VOLTS)
    if command is C.GET_VI and isinstance(volts, int) and abs(value[0] - volts) > 1:
        return [f"volts {value[0]} but GET VOLTS said {values[C.GET_VOLTS]}"]
    if command is C.GET_ENCODERS:
        both = value
        singles = (values.get(C.GET_ENCODER_1), values.get(C.GET_ENCODER_2))
        out = []
        for k, (single, cmd) in enumerate(
            zip(singles, (C.GET_ENCODER_1, C.GET_ENCODER_2), strict=True)
        ):
            if not isinstance(single, int):
                continue
            allowed = MAX_COUNT_RATE * abs(times[C.GET_ENCODERS] - times[cmd]) + 2
            if abs(p.wrap_int32(single - both[k])) > allowed:
                out.append(f"encoder {k + 1}: {single} alone, {both[k]} in GET ENCODERS")
        return out
    return []


# -- every SET ------------------------------------------------------------------------------
def _sets(ctx: Md49Context) -> Generator[Exchange, Capture, None]:
    C = p.Command
    readback = (
        (C.SET_MODE, C.GET_MODE, (1, 0)),
        (C.SET_ACCELERATION, C.GET_ACCELERATION, (10,)),
        (C.SET_SPEED_1, C.GET_SPEED_1, (148, 128)),
        (C.SET_SPEED_2_TURN, C.GET_SPEED_2, (148, 128)),
    )
    for set_cmd, get_cmd, written in readback:
        problems, seen = [], []
        for value in written:
            cap = yield _set(set_cmd, value)
            if noise := _silence(cap):
                problems.append(noise)
            got, problem, _ = yield from _get(ctx, get_cmd)
            seen.append(got)
            if problem or got != value:
                problems.append(f"wrote {value}, {get_cmd.name} read {problem or got}")
        measured = ", ".join(f"{w} → {s}" for w, s in zip(written, seen, strict=True))
        ctx.record(_name(set_cmd), not problems, measured, _expected(set_cmd), "; ".join(problems))
    for command in (C.DISABLE_REGULATOR, C.ENABLE_REGULATOR):
        cap = yield _set(command)
        noise = _silence(cap)
        ctx.record(_name(command), not noise, noise or "no reply", _expected(command), noise)
    cap = yield _set(C.RESET_ENCODERS)
    problems = [noise] if (noise := _silence(cap)) else []
    value, problem, after = yield from _get(ctx, C.GET_ENCODERS)
    allowed = MAX_COUNT_RATE * (after.t_write - cap.t_write) + 2
    if problem:
        problems.append(f"GET ENCODERS: {problem}")
    elif max(abs(v) for v in value) > allowed:  # type: ignore[union-attr]
        problems.append(f"counters {value} after the reset (at most ±{allowed:.0f})")
    ctx.record(
        _name(C.RESET_ENCODERS), not problems, f"then {value}", _expected(C.RESET_ENCODERS),
        "; ".join(problems),
    )  # fmt: skip


# -- motion: counting and the watchdog ------------------------------------------------------
def _drive(speed: int) -> list[Exchange]:
    """SET SPEED 1 and 2 to `speed` (mode 1, signed units)."""
    byte = p.speed_byte(speed, 1)
    return [_set(p.Command.SET_SPEED_1, byte), _set(p.Command.SET_SPEED_2_TURN, byte)]


def _counts(ctx: Md49Context) -> Generator[Exchange, Capture, tuple[tuple[int, int], float] | None]:
    value, problem, cap = yield from _get(ctx, p.Command.GET_ENCODERS)
    return None if problem else (value, cap.t_write)  # type: ignore[return-value]


def _rate(a, b) -> tuple[float, float] | None:
    if a is None or b is None or b[1] <= a[1]:
        return None
    dt = b[1] - a[1]
    return tuple(p.wrap_int32(y - x) / dt for x, y in zip(a[0], b[0], strict=True))  # type: ignore[return-value]


def _counting(ctx: Md49Context) -> Generator[Exchange, Capture, None]:
    nominal = p.RATED_RPM / 60.0 * ctx.counts_per_rev * TEST_SPEED / p.FULL_COMMAND
    span = QUICK_COUNT_SPAN if ctx.quick else COUNT_SPAN
    yield _set(p.Command.SET_MODE, 1)
    yield _set(p.Command.SET_ACCELERATION, 10)
    rates = []
    for speed in (TEST_SPEED, -TEST_SPEED):
        for ex in _drive(speed):
            yield ex
        yield Exchange(timeout=SETTLE)
        a = yield from _counts(ctx)
        yield Exchange(timeout=span)
        b = yield from _counts(ctx)
        rates.append(_rate(a, b))
    for ex in _drive(0):
        yield ex
    problems = []
    if None in rates:
        problems.append("GET ENCODERS failed")
    else:
        for k in (0, 1):
            fwd, rev = rates[0][k], rates[1][k]
            for r in (fwd, rev):
                if abs(abs(r) / nominal - 1.0) > RATE_TOL:
                    problems.append(f"motor {k + 1}: {r:+.0f} counts/s")
            if fwd * rev >= 0:
                problems.append(f"motor {k + 1}: does not reverse ({fwd:+.0f}, {rev:+.0f})")
        ctx.rates = (abs(rates[0][0]), abs(rates[0][1]))
    measured = "; ".join(
        f"{label}: {r[0]:+.0f}, {r[1]:+.0f} counts/s"
        for label, r in zip((f"+{TEST_SPEED}", f"-{TEST_SPEED}"), rates, strict=True)
        if r is not None
    )
    expected = f"±{nominal:.0f} counts/s ± {RATE_TOL:.0%} ({ctx.counts_per_rev} cpr)"
    ctx.record(
        "md49.encoder_counting", not problems, measured or "-", expected, "; ".join(problems)
    )


def _driven_for(ctx: Md49Context, a, b) -> float | None:
    """How long the motors turned between two counter readings (at the measured rate)."""
    if a is None or b is None or ctx.rates is None:
        return None
    moved = [
        abs(p.wrap_int32(y - x)) / r
        for x, y, r in zip(a[0], b[0], ctx.rates, strict=True)
        if r > 0.2 * MAX_COUNT_RATE * TEST_SPEED / p.FULL_COMMAND  # a motor that really turned
    ]
    return statistics.fmean(moved) if moved else None


def _unattended(ctx: Md49Context) -> Generator[Exchange, Capture, tuple[float | None, float, str]]:
    """Drive, then send nothing for SILENCE s: (seconds the motors turned, silence, noise)."""
    for ex in _drive(TEST_SPEED):
        yield ex
    yield Exchange(timeout=SETTLE)
    for ex in _drive(TEST_SPEED):  # refresh with SET SPEED ≈ 50 ms before this reading: the
        yield ex  # count is right whether any command or only a SET refreshes the timer [OPEN]
    a = yield from _counts(ctx)
    quiet = yield Exchange(timeout=SILENCE)
    b = yield from _counts(ctx)
    for ex in _drive(0):
        yield ex
    span = 0.0 if a is None or b is None else b[1] - a[1]
    return _driven_for(ctx, a, b), span, _silence(quiet)


def _watchdog(ctx: Md49Context) -> Generator[Exchange, Capture, None]:
    C = p.Command
    no_motion = "no motion to time (encoder counting failed)"
    cap = yield _set(C.DISABLE_TIMEOUT)
    noise = _silence(cap)
    ctx.record(_name(C.DISABLE_TIMEOUT), not noise, noise or "no reply", "no reply", noise)
    if not ctx.quick:
        driven, span, noise = yield from _unattended(ctx)
        expected = f"turning all {SILENCE:g} s"
        if driven is None:
            ctx.record("md49.timeout_disabled", False, "-", expected, no_motion)
        else:
            ok = driven >= span - WATCHDOG_TOL and not noise
            detail = noise or ("" if ok else f"stopped after {driven:.2f} s with timeout disabled")
            measured = f"turned {driven:.2f} s of {span:.2f} s"
            ctx.record("md49.timeout_disabled", ok, measured, expected, detail)
    cap = yield _set(C.ENABLE_TIMEOUT)
    noise = _silence(cap)
    ctx.record(_name(C.ENABLE_TIMEOUT), not noise, noise or "no reply", "no reply", noise)
    driven, span, noise = yield from _unattended(ctx)
    expected = f"stopped after {WATCHDOG:g} ± {WATCHDOG_TOL:g} s"
    if driven is None:
        ctx.record("md49.timeout", False, "-", expected, no_motion)
        return
    ok = abs(driven - WATCHDOG) <= WATCHDOG_TOL and not noise
    detail = noise or ("" if ok else f"the motors turned {driven:.2f} s after the last command")
    measured = f"stopped after {driven:.2f} s (of {span:.2f} s)"
    ctx.record("md49.timeout", ok, measured, expected, detail)


# -- over everything captured ---------------------------------------------------------------
def _timing(ctx: Md49Context) -> Generator[Exchange, Capture, None]:
    problems, fastest = too_fast(ctx)
    ok = bool(ctx.replies) and not problems
    measured = f"fastest {fastest}"
    detail = "; ".join(problems[:3]) or measured
    ctx.record("md49.line_rate", ok, measured, CHECKS["md49.line_rate"][0], detail)
    record_latency(ctx, "md49.reply_latency", LATENCY_LIMIT)
    return
    yield  # a probe with no exchange of its own


def _cleanup(ctx: Md49Context) -> Generator[Exchange, Capture, None]:
    C = p.Command
    for command, data in (
        (C.SET_MODE, 0),
        (C.SET_SPEED_1, 128),
        (C.SET_SPEED_2_TURN, 128),
        (C.SET_ACCELERATION, 5),
        (C.ENABLE_REGULATOR, None),
        (C.ENABLE_TIMEOUT, None),
    ):
        yield Exchange(p.encode(command, data), timeout=0.01)


PING = Exchange(p.encode(p.Command.GET_VERSION), timeout=REPLY_TIMEOUT, done=bool)
PROBES: tuple[Probe, ...] = (
    Probe(fixed(*(_name(c) for c in _GETS)), _queries),
    Probe(
        fixed(
            *(
                _name(c)
                for c in _SETS
                if c not in (p.Command.DISABLE_TIMEOUT, p.Command.ENABLE_TIMEOUT)
            )
        ),
        _sets,
    ),
    Probe(fixed("md49.encoder_counting"), _counting),
    Probe(
        lambda ctx: (
            _name(p.Command.DISABLE_TIMEOUT),
            *(() if ctx.quick else ("md49.timeout_disabled",)),
            _name(p.Command.ENABLE_TIMEOUT),
            "md49.timeout",
        ),
        _watchdog,
    ),
    Probe(fixed("md49.line_rate", "md49.reply_latency"), _timing),
    Probe(fixed(), _cleanup, always=True),
)
