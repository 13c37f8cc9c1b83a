"""CAN wheel-tick node conformance (md49-emg49-can.md §4): listened frames against the shipped DBC.

The node speaks unasked, so its checks are a pure function of what was heard (`judge`): for each
message of the DBC its frame format, its period against `GenMsgCycleTime`, its sequence counter,
its signals against their DBC ranges and the layout's reserved bits, plus what the semantics of
§4 add (count deltas an EMG49 can make, uptime that advances with the schedule, no error flag).
Frames of other IDs are someone else's traffic and are only counted.
"""

from __future__ import annotations

import itertools
import statistics
from collections.abc import Callable

import can

from dcl_hil.conformance.report import CheckResult
from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder.emg49 import count_delta

REF = "md49-emg49-can.md"
DURATION, QUICK_DURATION = 3.5, 2.2  # s listened (≥ 3 / 2 WHEEL_STATUS frames at 1 Hz)
PERIOD_TOL = 0.05
UPTIME_TOL_MS = 50.0
MAX_COUNT_RATE = 2336.0  # counts/s at the EMG49's 143 rpm no-load speed (§1)
COUNT_MARGIN = 1.5
_FLAGS = {0x01: "left encoder fault", 0x02: "right encoder fault"}
_FLAGS |= {0x04: "counter reset since boot", 0x08: "TX overflow"}

CHECKS: dict[str, tuple[str, str]] = {
    "can.wheel_ticks.frames": (
        "WHEEL_TICKS 0x120: standard 11-bit ID, data frame, DLC 8, decodes with the DBC",
        "§4",
    ),
    "can.wheel_ticks.period": (
        f"median interval = GenMsgCycleTime (167 ms, 6 Hz) ± {PERIOD_TOL:.0%}",
        "§4",
    ),
    "can.wheel_ticks.seq": ("seq +1 per frame, 255 → 0: no gap, no duplicate", "§4"),
    "can.wheel_ticks.signals": (
        "every signal within its DBC range; latch_age below its 127.5 ms saturation",
        "§4",
    ),
    "can.wheel_ticks.counts": (
        "count deltas (modulo 2²⁴) no larger than an EMG49 turns in the time between the "
        "frames (2336 counts/s × 1.5)",
        "§1, §4",
    ),
    "can.wheel_status.frames": (
        "WHEEL_STATUS 0x121: standard 11-bit ID, data frame, DLC 8, decodes with the DBC",
        "§4",
    ),
    "can.wheel_status.period": (
        f"median interval = GenMsgCycleTime (1000 ms) ± {PERIOD_TOL:.0%}",
        "§4",
    ),
    "can.wheel_status.seq": ("its own seq +1 per frame: no gap, no duplicate", "§4"),
    "can.wheel_status.signals": (
        "every signal within its DBC range; flag bits 4–7 and the reserved byte zero",
        "§4",
    ),
    "can.wheel_status.uptime": (
        f"uptime_ms advances by 1000 ms per frame (± {UPTIME_TOL_MS:.0f} ms), never back",
        "§4",
    ),
    "can.wheel_status.flags": (
        "no error flag: encoder faults, counter reset since boot, TX overflow all clear",
        "§4",
    ),
    "can.bus.error_frames": ("no error frame (bus-off, error passive, …) while listening", "§5"),
}

SILENT = (
    "no frame at all: check the node's power, the bus bitrate (500 kbit/s), termination (120 Ω at "
    "both ends), that the interface is up (ip link set can0 up type can bitrate 500000) and the "
    "adapter cable"
)


def judge(frames: list[can.Message], duration: float) -> list[CheckResult]:
    """Every check of `CHECKS` over the frames heard in `duration` s, in `CHECKS` order."""
    results: dict[str, CheckResult] = {}

    def record(name: str, problems: list[str], measured: str) -> None:
        expected = CHECKS[name][0]
        detail = "; ".join(problems[:4]) + (
            f" (+{len(problems) - 4} more)" if len(problems) > 4 else ""
        )
        results[name] = CheckResult(name, not problems, measured, expected, detail)

    if not frames:
        for name, (expected, _) in CHECKS.items():
            detail = f"{SILENT} (listened {duration:g} s)"
            results[name] = CheckResult(name, False, "no frames", expected, detail)
        return list(results.values())
    db = can_codec.database()
    errors = [m for m in frames if m.is_error_frame]
    ours = (can_codec.TICKS_ID, can_codec.STATUS_ID)
    others = sum(1 for m in frames if not m.is_error_frame and m.arbitration_id not in ours)
    record(
        "can.bus.error_frames",
        [f"{len(errors)} error frames (first id 0x{errors[0].arbitration_id:03X})"]
        if errors
        else [],
        f"{len(errors)} error frames, {others} frames of other IDs",
    )
    data_frames = [m for m in frames if not m.is_error_frame]
    for prefix, frame_id, extra in (
        ("can.wheel_ticks", can_codec.TICKS_ID, _ticks_checks),
        ("can.wheel_status", can_codec.STATUS_ID, _status_checks),
    ):
        message = db.get_message_by_frame_id(frame_id)
        mine = [m for m in data_frames if m.arbitration_id == frame_id]
        decoded, problems = [], []
        for m in mine:
            if m.is_extended_id or m.is_remote_frame or m.dlc != message.length:
                problems.append(
                    f"{'extended' if m.is_extended_id else 'standard'} "
                    f"{'remote' if m.is_remote_frame else 'data'} frame, DLC {m.dlc}"
                )
                continue
            try:
                decoded.append((m.timestamp, message.decode(bytes(m.data)), bytes(m.data)))
            except Exception as exc:  # cantools raises several types for a bad payload
                problems.append(f"undecodable {bytes(m.data).hex()}: {exc}")
        if not mine:
            problems.append(f"no 0x{frame_id:03X} frame in {duration:g} s")
        record(f"{prefix}.frames", problems, f"{len(mine)} frames, {len(decoded)} decoded")
        period = message.cycle_time / 1000.0
        _period_and_seq(record, prefix, decoded, period)
        signal_problems = [
            f"{s.name} = {d[s.name]} outside [{s.minimum}, {s.maximum}]"
            for _, d, _ in decoded
            for s in message.signals
            if s.minimum is not None and not s.minimum <= d[s.name] <= s.maximum
        ]
        extra(record, decoded, period, signal_problems)
    order = list(CHECKS)
    return sorted(results.values(), key=lambda r: order.index(r.name))


Record = Callable[[str, list[str], str], None]


def _period_and_seq(record: Record, prefix: str, decoded: list, period: float) -> None:
    times = [t for t, _, _ in decoded]
    intervals = [b - a for a, b in itertools.pairwise(times)]
    if intervals:
        median = statistics.median(intervals)
        ok = abs(median / period - 1.0) <= PERIOD_TOL
        problems = [] if ok else [f"median interval {median * 1000:.1f} ms"]
        measured = f"median {median * 1000:.1f} ms, max {max(intervals) * 1000:.1f} ms"
    else:
        problems, measured = [f"{len(times)} frame(s): no interval to measure"], "-"
    record(f"{prefix}.period", problems, measured)
    seqs = [d["seq"] for _, d, _ in decoded]
    problems = []
    for a, b in itertools.pairwise(seqs):
        gap = (b - a) % 256
        if gap != 1:
            problems.append(
                f"seq {a} → {b}" + (" (duplicate)" if gap == 0 else f" ({gap - 1} lost)")
            )
    if len(seqs) < 2:
        problems.append("fewer than two frames")
    record(f"{prefix}.seq", problems, f"{len(seqs)} frames, {len(problems)} breaks")


def _ticks_checks(record: Record, decoded: list, period: float, problems: list[str]) -> None:
    if not decoded:
        problems.append("no decoded frame to check")
    saturated = sum(1 for _, d, _ in decoded if d["latch_age"] >= can_codec.LATCH_AGE_MAX_MS)
    if saturated:
        problems.append(f"latch_age saturated (≥ 127.5 ms) in {saturated} frames")
    ages = [d["latch_age"] for _, d, _ in decoded]
    measured = f"latch_age max {max(ages):.1f} ms" if ages else "-"
    record("can.wheel_ticks.signals", problems, measured)
    jumps, largest = [], 0
    for (ta, a, _), (tb, b, _) in itertools.pairwise(decoded):
        # the physical bound is the time that passed, whatever seq claims (a reboot resets it)
        allowed = COUNT_MARGIN * MAX_COUNT_RATE * max(tb - ta, period) + 2
        for side in ("left_count", "right_count"):
            delta = count_delta(b[side], a[side], 24)
            largest = max(largest, abs(delta))
            if abs(delta) > allowed:
                jumps.append(f"{side} jumped {delta:+d} counts in {tb - ta:.3f} s")
    measured = f"largest delta {largest} counts"
    record(
        "can.wheel_ticks.counts", jumps if len(decoded) > 1 else ["fewer than two frames"], measured
    )


def _status_checks(record: Record, decoded: list, period: float, problems: list[str]) -> None:
    if not decoded:
        problems.append("no decoded frame to check")
    for _, _, raw in decoded:
        if raw[4] & 0xF0 or raw[7]:
            problems.append(f"flag byte 0x{raw[4]:02X}, reserved byte 0x{raw[7]:02X}")
    volts = [d["supply_voltage"] for _, d, _ in decoded]
    record("can.wheel_status.signals", problems, f"supply {volts[-1]:.1f} V" if volts else "-")
    problems = []
    for (_, a, _), (_, b, _) in itertools.pairwise(decoded):
        step = b["uptime_ms"] - a["uptime_ms"]
        gap = max(1, (b["seq"] - a["seq"]) % 256)
        if step < 0:
            problems.append(f"uptime went back {a['uptime_ms']} → {b['uptime_ms']} ms (a reboot)")
        elif abs(step - gap * period * 1000.0) > UPTIME_TOL_MS:
            problems.append(f"uptime advanced {step} ms in {gap} period(s)")
    if len(decoded) < 2:
        problems.append("fewer than two frames")
    last = f"uptime {decoded[-1][1]['uptime_ms']} ms" if decoded else "-"
    record("can.wheel_status.uptime", problems, last)
    seen = 0
    for _, _, raw in decoded:
        seen |= raw[4] & 0x0F
    named = [text for bit, text in _FLAGS.items() if seen & bit]
    problems = [", ".join(named)] if named else [] if decoded else ["no decoded frame to check"]
    record("can.wheel_status.flags", problems, f"flags 0x{seen:X}")
