"""`dcl-hil serve encoders --faults` in real time, seen from outside: the MD49 over its pty and over
RFC 2217 by this project's MD49 driver, the CAN node through its SLCAN pty (`--link`) by unmodified
python-can `slcan` and this project's CAN driver.

Three servers start at once (MD49 for the pty client, MD49 for the RFC 2217 client, CAN), each
with a schedule of every kind of its device one after the other, and three clients record what
they see for ~10 s in threads; the tests then judge the records. Times are seconds from the moment
the ports file was written (its mtime), which is when the schedule starts. Observations near a
transition (within `EDGE`) are not judged: the host's clock and the loop's differ by that much.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import statistics
import subprocess
import sys
import threading
import time

import can
import pytest
import yaml

from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder import md49_protocol as p
from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY
from dcl_hil.drivers.encoder.errors import EncoderError
from dcl_hil.drivers.encoder.md49 import MD49
from tests.conftest import REPO
from tests.fault_odometry import integrate

pytestmark = pytest.mark.realtime

# Where SerialEndpoint keeps a pty link (`--link`), the MD49 pty client opens the link: an unplug
# may give the board another pty, as udev may give a re-plugged adapter another ttyUSB.

RIM = 0.9  # m/s, both wheels (near the EMG49's top speed, so its counters are far from 0 soon)
COUNTS_PER_S = RIM / 0.0625 * 980 / (2 * 3.141592653589793)  # 2246
PERIOD = 1.0 / 6.0
EDGE = 0.15
RUN = 10.0  # s of observation
SERVICE = 0.002  # s: the servers' service period (three of them share the CPU with the clients)
# After a silence the MD49 driver keeps its baseline only when the counts cannot be counts since a
# power-on (> 2 × 2336 counts/s × the gap): each silent fault starts late enough for that.
MD49_FAULTS = [
    {"at": 2.0, "duration": 1.0, "device": "md49", "kind": "short_reply", "keep": 1},
    {"at": 3.6, "duration": 1.0, "device": "md49", "kind": "no_reply"},
    {"at": 5.0, "duration": 0.8, "device": "md49", "kind": "voltage", "volts": 15.0},
    {"at": 6.2, "device": "md49", "kind": "motor_fault", "motor": 2, "fault": "short"},
    {"at": 7.0, "duration": 1.0, "device": "md49", "kind": "unplug"},
    {"at": 9.2, "device": "md49", "kind": "timeout"},
]
COMMAND_AT = 8.6  # the MD49 client sends SET SPEED (from then on the board drives the wheels)
CAN_FAULTS = [
    {"at": 1.5, "duration": 0.6, "device": "can", "kind": "drop", "rate": 1.0},
    {"at": 2.6, "duration": 0.5, "device": "can", "kind": "stall"},
    {"at": 3.5, "duration": 1.0, "device": "can", "kind": "late", "delay": 0.2},
    {"at": 5.0, "duration": 0.5, "device": "can", "kind": "bus_off"},
    {"at": 6.1, "device": "can", "kind": "counter_reset"},
    {"at": 7.1, "device": "can", "kind": "reboot"},
    {"at": 8.0, "duration": 1.0, "device": "can", "kind": "stuck"},
]


def start(tmp, name: str, device: str, faults: list[dict]) -> tuple[subprocess.Popen, dict]:
    folder = tmp / name
    folder.mkdir()
    (folder / "faults.yaml").write_text(yaml.safe_dump(faults))
    args = ["--faults", str(folder / "faults.yaml"), "--fault-log", str(folder / "log.jsonl")]
    args += ["--link", str(folder / f"{device}-link")]
    args += ["--ports-file", str(folder / "ports.json"), "--duration", str(RUN + 3)]
    args += ["--period", str(SERVICE)]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dcl_hil",
            "serve",
            "encoders",
            f"--{device}",
            f"--speed={RIM},{RIM}",
            *args,
        ],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    return proc, {"folder": folder, "proc": proc}


def wait_ports(server: dict) -> None:
    ports = server["folder"] / "ports.json"
    deadline = time.monotonic() + 20
    while not ports.exists():
        if server["proc"].poll() is not None or time.monotonic() > deadline:
            server["proc"].kill()
            raise RuntimeError(f"serve encoders did not start: {server['proc'].communicate()[1]}")
        time.sleep(0.005)
    server["ports"] = json.loads(ports.read_text())
    server["t0"] = os.stat(ports).st_mtime


def observe(server: dict, watch, *args) -> None:
    """In a thread: as soon as this server is up, watch it (an error is kept for the tests)."""
    out = args[-1]
    try:
        wait_ports(server)
        watch(server, *args)
    except Exception as exc:  # reported by the fixture, not lost in the thread
        out["error"] = repr(exc)


def watch_md49(server: dict, url_key: str, out: dict) -> None:
    """Poll encoders, volts and error every 0.1 s; SET SPEED at COMMAND_AT, then the speeds too.
    Each record: (time the request went out, time it ended, what, value or None if it failed)."""
    t0, rec = server["t0"], out.setdefault("md49", [])
    timeout = 0.05 if url_key == "pty" else 0.2  # RFC 2217 replies take a few polls of pyserial
    ports = server["ports"]["md49"]
    url = ports.get("link", ports["pty"]) if url_key == "pty" else ports[url_key]
    md49 = MD49(url, timeout=timeout, retries=0, reopen_attempts=1, backoff=0.02)
    commanded = False
    out["connected"] = time.time() - t0
    with md49:
        while (now := time.time() - t0) < RUN:
            if now > COMMAND_AT and not commanded:
                md49.set_speeds(200, 200)
                commanded = True
            for what, ask in (
                ("ticks", md49.read_encoders),
                ("volts", md49.volts),
                ("error", md49.error),
                ("speeds", md49.speeds if commanded else None),
            ):
                if ask is None:
                    continue
                t = time.time() - t0
                try:
                    value = ask()
                except EncoderError:
                    value = None
                rec.append((t, time.time() - t0, what, value))
            time.sleep(max(0.0, 0.1 - (time.time() - t0 - now)))
    out["md49_discontinuities"] = md49.discontinuities


def watch_can(server: dict, out: dict) -> None:
    t0, frames, samples = server["t0"], [], []
    with can.Bus(
        interface="slcan",
        channel=server["ports"]["can"]["link"],
        bitrate=500000,
        sleep_after_open=0,
        ignore_config=True,
    ) as bus:
        driver = CanWheelEncoder(bus)
        while time.time() - t0 < RUN:
            msg = bus.recv(0.05)
            if msg is None:
                continue
            frames.append((msg.timestamp - t0, msg.arbitration_id, bytes(msg.data)))
            if (s := driver.feed(msg)) is not None:
                samples.append(s)
    out.update(frames=frames, samples=samples, driver=driver)


@pytest.fixture(scope="module")
def observed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("encfaults")
    servers = {
        name: start(tmp, name, device, faults)[1]
        for name, device, faults in (
            ("pty", "md49", MD49_FAULTS),
            ("rfc2217", "md49", MD49_FAULTS),
            ("can", "can", CAN_FAULTS),
        )
    }
    try:
        records: dict[str, dict] = {name: {} for name in servers}
        threads = [
            threading.Thread(target=observe, args=(servers[k], watch_md49, k, records[k]))
            for k in ("pty", "rfc2217")
        ]
        threads.append(
            threading.Thread(target=observe, args=(servers["can"], watch_can, records["can"]))
        )
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=RUN + 30)
        errors = {name: r["error"] for name, r in records.items() if "error" in r}
        if errors:
            pytest.fail(f"observing the servers failed: {errors}")
        for name, server in servers.items():
            records[name]["server"] = server
        yield records
    finally:
        for server in servers.values():
            with contextlib.suppress(ProcessLookupError):
                server["proc"].terminate()
            server["proc"].wait(timeout=10)


def inside(t: float, start: float, end: float) -> bool:
    return start + EDGE < t < end - EDGE


def outside(t: float, windows) -> bool:
    return all(not (start - EDGE < t < end + EDGE) for start, end in windows)


# -- MD49 -------------------------------------------------------------------------------------
def answers(rec, what: str | None, start: float, end: float) -> list:
    """Values of the `what` requests (None: any) answered within (start, end) ± EDGE, by when
    they ended."""
    return [
        v for _, t, w, v in rec if what in (w, None) and v is not None and inside(t, start, end)
    ]


def silent(rec, what: str | None, start: float, end: float) -> bool:
    """`what` (None: anything) was being asked during the window (a request may outlast it: the
    driver's retries and reopens) and no answer came within it."""
    asked = [
        t for t, t_end, w, _ in rec if what in (w, None) and t < end - EDGE and t_end > start + EDGE
    ]
    return bool(asked) and not answers(rec, what, start, end)


def show(rec, start: float, end: float) -> str:
    """The records around a window, for an assertion's message."""
    near = [r for r in rec if r[0] < end + 0.5 and r[1] > start - 0.5]
    return "\n".join(f"{a:6.3f}-{b:6.3f} {w:6} {v!r:.60}" for a, b, w, v in near)


@pytest.mark.parametrize("transport", ["pty", "rfc2217"])
def test_md49_kinds_are_seen_by_the_driver(observed, transport):
    rec = observed[transport]["md49"]
    connected = observed[transport]["connected"]
    assert connected < 2.0 - EDGE, f"the client could open the port only at {connected:.1f} s"
    # short_reply keep 1: GET ENCODERS (8 bytes) fails, GET VOLTS (1 byte) is whole
    assert silent(rec, "ticks", 2.0, 3.0), show(rec, 2.0, 3.0)
    whole = set(answers(rec, "volts", 2.0, 3.0))
    # (over RFC 2217 the driver's reopen after the miss may outlast the window: nothing asked)
    assert whole == {24} if transport == "pty" else whole <= {24}
    # no_reply: nothing answers
    assert silent(rec, None, 3.6, 4.6), show(rec, 3.6, 4.6)
    # voltage: 15 V and UNDER 16V, then back
    assert set(answers(rec, "volts", 5.0, 5.8)) == {15}
    assert set(answers(rec, "error", 5.0, 5.8)) == {p.ERR_UNDER_16V}
    assert set(answers(rec, "volts", 5.8, 7.0)) == {24}
    # motor_fault: latched until the unplug's power cycle
    assert set(answers(rec, "error", 6.2, 7.0)) == {p.ERR_MOTOR2_SHORT}
    assert set(answers(rec, "error", 8.0, RUN)) == {0}
    # unplug: silence, then the power-on state (encoders from 0)
    assert silent(rec, None, 7.0, 8.0), show(rec, 7.0, 8.0)
    t, first = next((t, v) for _, t, w, v in rec if w == "ticks" and v is not None and t > 8.0)
    assert first.flags & DISCONTINUITY
    assert 0 <= first.left <= COUNTS_PER_S * (t - 8.0 + EDGE)
    # timeout at 9.2 s: the speed registers to stop although the host keeps talking
    assert set(answers(rec, "speeds", COMMAND_AT, 9.2)) == {(200, 200)}
    assert set(answers(rec, "speeds", 9.2, RUN)) == {(128, 128)}


@pytest.mark.parametrize("transport", ["pty", "rfc2217"])
def test_md49_driver_recovers_without_losing_distance(observed, transport):
    """Until SET SPEED (COMMAND_AT) the wheels roll at RIM: every delta the odometry adds matches
    them; the only re-baseline is the power cycle, and no_reply / short_reply cost nothing."""
    timed = [(t, v) for _, t, w, v in observed[transport]["md49"] if w == "ticks" and v]
    samples = [v for t, v in timed if t < COMMAND_AT]
    total, gaps = integrate(samples)
    rebased = [t for t, v in timed[1:] if v.flags & DISCONTINUITY]
    assert len(gaps) == 1 and len(rebased) == 1 and 8.0 - EDGE < rebased[0] < 8.0 + 5 * EDGE
    assert observed[transport]["md49_discontinuities"] == 1
    for a, b in itertools.pairwise(samples):
        if not b.flags & DISCONTINUITY:  # no jump: each delta is what the wheels turned
            expected = COUNTS_PER_S * (b.device_time - a.device_time)
            assert abs((b.left - a.left) - expected) <= 0.05 * COUNTS_PER_S  # host timing
    span = sum(b.device_time - a.device_time for a, b in itertools.pairwise(samples)) - (
        gaps[0][1] - gaps[0][0]
    )
    assert total == pytest.approx(COUNTS_PER_S * span, abs=0.05 * COUNTS_PER_S)


@pytest.mark.parametrize("name", ["pty", "can"])
def test_the_fault_log_has_the_schedule_times(observed, name):
    server = observed[name]["server"]
    events = [
        json.loads(line) for line in (server["folder"] / "log.jsonl").read_text().splitlines()
    ]
    faults = MD49_FAULTS if name == "pty" else CAN_FAULTS
    starts = [(e["kind"], e["t"]) for e in events if e["phase"] == "start"]
    assert [k for k, _ in starts] == [f["kind"] for f in faults]
    for (_, t), fault in zip(starts, faults, strict=True):
        assert abs(t - fault["at"]) <= SERVICE  # within one service period
    ends = {e["kind"]: e["t"] for e in events if e["phase"] == "end"}
    for fault in faults:
        if "duration" in fault:
            assert abs(ends[fault["kind"]] - fault["at"] - fault["duration"]) <= SERVICE
    assert all(e["device"] == faults[0]["device"] and e["robot"] is None for e in events)


# -- CAN --------------------------------------------------------------------------------------
def ticks_of(frames):
    return [(t, can_codec.decode(i, data)) for t, i, data in frames if i == can_codec.TICKS_ID]


def test_can_kinds_are_seen_by_python_can_slcan(observed):
    rec = observed["can"]
    ticks = ticks_of(rec["frames"])
    statuses = [can_codec.decode(i, d) for t, i, d in rec["frames"] if i == can_codec.STATUS_ID]
    times = [t for t, _ in ticks]
    # drop 1.5–2.1: no frame; their seq numbers are used up
    assert not any(inside(t, 1.5, 2.1) for t in times)
    # stall 2.6–3.1: nothing, then the held frames at once
    assert not any(inside(t, 2.6, 3.1) for t in times)
    first = next(t for t in times if t > 3.1 - EDGE)
    assert first < 3.1 + EDGE and sum(first <= t < first + 0.06 for t in times) >= 3
    # late 3.5–4.5: on the grid of the node's latch times plus 0.2 s
    offsets = [(t, t - f.seq * PERIOD) for t, f in ticks if t < 7.1]  # before the reboot
    base = statistics.median(o for t, o in offsets if t < 1.5)
    late = [o - base for t, o in offsets if inside(t, 3.7, 4.5)]
    assert late and all(abs(d - 0.2) < 0.03 for d in late)
    # bus_off 5.0–5.5: nothing, then TX overflow in WHEEL_STATUS
    assert not any(inside(t, 5.0, 5.5) for t in times)
    assert any(s.flags & can_codec.FLAG_TX_OVERFLOW for s in statuses)
    # counter_reset 6.1: the sticky flag; reboot 7.1: uptime and seq restart
    assert any(s.flags & can_codec.FLAG_COUNTER_RESET for s in statuses)
    assert any(b.uptime_ms < a.uptime_ms for a, b in itertools.pairwise(statuses))
    assert next(f.seq for t, f in ticks if t > 7.1) == 0
    # stuck 8.0–9.0: the counts stand still
    assert len({f.left for t, f in ticks if inside(t, 8.0, 9.0)}) == 1


def test_can_driver_recovers_without_losing_distance(observed):
    """Losses, stalls, late frames and bus-off cost no distance; the reset and the reboot one
    tick interval each (re-baselines, never a jump); stuck hides the second it lasted."""
    samples, driver = observed["can"]["samples"], observed["can"]["driver"]
    t0 = observed["can"]["server"]["t0"]  # python-can slcan stamps with time.time()
    total, gaps = integrate(samples)
    assert driver.discontinuities == 2 and driver.restarts == 1
    for (a, b), at in zip(gaps, (6.1, 7.1), strict=True):
        assert a - t0 < at + EDGE and at - EDGE < b - t0 < at + PERIOD + EDGE
    for a, b in itertools.pairwise(samples):
        if not b.flags & DISCONTINUITY:  # never backwards, never more than the wheels turned
            gap = (b.seq - a.seq) % 256
            assert 0 <= b.left - a.left <= COUNTS_PER_S * gap * PERIOD + 2
    expected = sum(
        COUNTS_PER_S * ((b.seq - a.seq) % 256) * PERIOD
        for a, b in itertools.pairwise(samples)
        if not b.flags & DISCONTINUITY
    )
    assert expected - total == pytest.approx(COUNTS_PER_S * 1.0, abs=4)  # what stuck hid
