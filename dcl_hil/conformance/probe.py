"""The sans-I/O core of a conformance run: probes that say what to send and judge what came back.

A probe is a generator. It yields `Exchange`s (bytes to write, how long to listen, when the reply
is complete) and is sent back a `Capture` of each (every chunk that arrived, with its arrival time
on the link's clock); from those it records `CheckResult`s in the `Context`. The probe never
touches a port or a clock, so the same probe runs over a pyserial port in real time and over a
lockstep `WirePort` in simulated time, and can be fed captured bytes in a test. `drive` is the
loop in between; `links.PortLink.exchange` is the I/O half.

A device that does not answer must not make a run hang or fail with a traceback. After
`DEAD_EXCHANGES` consecutive exchanges that expected a reply and got no byte, `drive` sends the
device's `ping` (a query it must always answer: a device in Protection Stop ignores scans, not
queries); if that goes unanswered too, or when a probe calls `Context.abort`, the remaining
probes do not run and each of their checks fails with the reason.
"""

from __future__ import annotations

import itertools
import statistics
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass, field

import numpy as np

from dcl_hil.conformance.report import CheckResult

DEAD_EXCHANGES = 3
REPLY_WIRE_TOL = 0.95  # a reply is "faster than the line" below 95 % of its bytes' wire time
QUIET_BYTES = 32  # a settled line: this many byte times without a byte, and at least
QUIET_MIN = 0.025  # s: above a USB adapter's latency timer (FTDI: 16 ms) plus a read's poll


class LinkLost(Exception):
    """The port or bus failed while in use (unplugged, the server went away)."""


@dataclass(frozen=True, slots=True)
class Exchange:
    """Write `send` (after discarding stale input if `flush`), then collect for up to `timeout` s;
    once `done(received)` holds, listen `grace` s more (to see bytes that should not be there);
    with `quiet`, stop as soon as no byte has come for `quiet` s (see `settle`)."""

    send: bytes = b""
    timeout: float = 1.0
    done: Callable[[bytes], bool] | None = None
    grace: float = 0.0
    flush: bool = True
    quiet: float = 0.0


@dataclass(frozen=True, slots=True)
class Capture:
    """What arrived after `t_write`, as (arrival time, bytes) chunks; listening ended at `t_end`."""

    t_write: float
    chunks: tuple[tuple[float, bytes], ...]
    t_end: float

    @property
    def data(self) -> bytes:
        return b"".join(c for _, c in self.chunks)

    def arrival(self, n: int) -> float | None:
        """When the first `n` bytes had all arrived (None if fewer came)."""
        total = 0
        for t, chunk in self.chunks:
            total += len(chunk)
            if total >= n:
                return t
        return None

    def last_arrival(self) -> float | None:
        return self.chunks[-1][0] if self.chunks else None

    def longest_gap(self) -> float:
        """The longest pause between two arrivals (0 for fewer than two chunks)."""
        times = [t for t, _ in self.chunks]
        return max((b - a for a, b in itertools.pairwise(times)), default=0.0)

    def quiet_at_end(self) -> float:
        """How long the line had been quiet when listening ended."""
        last = self.last_arrival()
        return self.t_end - (self.t_write if last is None else last)


Step = Generator[Exchange, Capture, None]


@dataclass(frozen=True, slots=True)
class Probe:
    """A probe and the checks it records (a function of the context: e.g. one per scan mode)."""

    checks: Callable[[Context], Iterable[str]]
    run: Callable[[Context], Step]
    always: bool = False  # runs even after an abort (cleanup: leave the device stopped)


@dataclass(slots=True)
class Context:
    """What the probes of one run share: results, the line's byte time, and `quick` mode."""

    byte_time: float
    quick: bool = False
    results: dict[str, CheckResult] = field(default_factory=dict)
    aborted: str | None = None
    dead: int = 0  # consecutive exchanges that expected a reply and got no byte
    identity: dict[str, object] = field(default_factory=dict)
    replies: list[tuple[str, int, float]] = field(default_factory=list)  # what, bytes, s to last

    def record(
        self, name: str, passed: bool, measured: str, expected: str, detail: str = ""
    ) -> None:
        if not passed and not detail:
            detail = measured
        self.results[name] = CheckResult(name, bool(passed), measured, expected, detail)

    def abort(self, reason: str) -> None:
        """Stop the run here: every check not yet recorded fails with `reason`."""
        if self.aborted is None:
            self.aborted = reason


def fixed(*names: str) -> Callable[[Context], tuple[str, ...]]:
    """The `checks` of a probe that always records the same names."""
    return lambda ctx: names


def quiet_time(byte_time: float, gap: float = 0.0) -> float:
    """How long a line must stay quiet to count as settled: `QUIET_BYTES` byte times, at least
    `QUIET_MIN`, and twice `gap`, the longest pause seen in what was streaming (a link that
    delivers in bursts, as a USB adapter's latency timer or ser2net do, is not quiet between)."""
    return max(QUIET_BYTES * byte_time, QUIET_MIN, 2.0 * gap)


def settle(send: bytes, byte_time: float, limit: float, gap: float = 0.0) -> Exchange:
    """Write `send` (a request that ends what the device is sending) and listen until the line
    has settled (`quiet_time`), at most `limit` s: a device still talking then did not stop.

    What was still on its way (a UART FIFO, a USB adapter's buffer, ser2net's) is read here with
    what it ends, not taken by the next request for the start of its reply: counted among that
    reply's bytes, it would look faster than the line since the request.
    """
    quiet = min(quiet_time(byte_time, gap), 0.5 * limit)
    return Exchange(send, timeout=limit, flush=False, quiet=quiet)


def settled(cap: Capture, ex: Exchange) -> bool:
    """Whether the line of a `settle` exchange `ex` went quiet before its limit."""
    return cap.quiet_at_end() >= ex.quiet * (1 - 1e-9)


def too_fast(ctx: Context) -> tuple[list[str], str]:
    """(replies that completed sooner after their request than their bytes take on the line,
    the fastest reply relative to its size, as text)."""
    bt = ctx.byte_time
    fast = [
        f"{what}: {n} bytes in {t * 1000:.2f} ms (wire {n * bt * 1000:.2f} ms)"
        for what, n, t in ctx.replies
        if t < REPLY_WIRE_TOL * n * bt
    ]
    best = min(ctx.replies, key=lambda r: r[2] / r[1], default=None)
    return fast, "-" if best is None else f"{best[2] * 1000:.2f} ms for {best[1]} B"


def record_latency(ctx: Context, name: str, limit: float) -> None:
    """`name`: request → last reply byte minus the reply's wire time, at most `limit` s."""
    expected = f"≤ {limit * 1000:.0f} ms"
    lat = [(t - n * ctx.byte_time, what) for what, n, t in ctx.replies]
    if not lat:
        ctx.record(name, False, "no replies", expected)
        return
    worst = max(lat)
    median = statistics.median(x for x, _ in lat)
    measured = f"median {median * 1000:.1f} ms, max {worst[0] * 1000:.1f} ms ({worst[1]})"
    ctx.record(name, worst[0] <= limit, measured, expected)


def drive(
    probes: Iterable[Probe],
    exchange: Callable[[Exchange], Capture],
    ctx: Context,
    *,
    ping: Exchange,
    silent_reason: str,
    describe: Callable[[str], str] = lambda name: "-",
) -> list[CheckResult]:
    """Run `probes` in order through `exchange`; return every declared check's result in order.

    `silent_reason` is the failure detail when the device stops answering, `ping` included (it
    should say what to check: port, baud rate, power); `describe(name)` is the expected text of
    a check that could not run.
    """
    order: list[str] = []
    for probe in probes:
        if ctx.aborted is None or probe.always:
            _run_one(probe, exchange, ctx, ping, silent_reason)
        names = list(probe.checks(ctx))
        for name in names:
            if name not in ctx.results:
                reason = ctx.aborted or "the probe ended without measuring this"
                ctx.record(name, False, "not measured", describe(name), f"not run: {reason}")
        order += [n for n in names if n not in order]
    return [ctx.results[n] for n in order]


def _run_one(
    probe: Probe,
    exchange: Callable[[Exchange], Capture],
    ctx: Context,
    ping: Exchange,
    silent: str,
) -> None:
    gen = probe.run(ctx)
    try:
        step = next(gen)
        while True:
            if ctx.aborted is not None and not probe.always:
                gen.close()
                return
            try:
                capture = exchange(step)
            except LinkLost as exc:
                gen.close()
                ctx.abort(f"the link failed: {exc}; check the cable, the adapter and the port")
                return
            if step.done is not None:
                ctx.dead = 0 if capture.chunks else ctx.dead + 1
                if ctx.dead >= DEAD_EXCHANGES:
                    ctx.dead = 0
                    if not exchange(ping).chunks:
                        ctx.abort(silent)
            step = gen.send(capture)
    except StopIteration:
        return


def line_share(t_write: float, chunks: list[tuple[float, int]], byte_time: float) -> float:
    """The most of the line a stream used since its request: max over arrivals of bytes so far
    over the bytes the line could carry by then (> 1: faster than the line).

    Only this bound is safe from the host's timing: a host that reads late (USB latency timers,
    scheduling), or an emulator that catches up after a stall, delivers in bursts that a
    windowed rate would take for a device sending too fast; no delay can put more bytes through
    than the line carries after the request left.
    """
    total, share = 0, 0.0
    for t, n in chunks:
        total += n
        if t > t_write:
            share = max(share, total * byte_time / (t - t_write))
    return share


def envelope_rate(points: list[tuple[float, int]]) -> float | None:
    """Rate of a count that grows steadily, from (arrival time, count so far) points.

    A host that reads late sees a count later than it was reached, never earlier, so the points
    lie on or to the right of the true line, and the slope of their upper envelope is the rate:
    the slope whose supporting line touches the first half and the second half alike (found by
    bisection: the difference of the two halves' highest intercepts grows with the slope).
    None if there are too few points or no time span.
    """
    if len(points) < 4 or points[-1][0] <= points[0][0]:
        return None
    t = np.array([x for x, _ in points], float)
    c = np.array([y for _, y in points], float)
    t -= t[0]
    half = len(points) // 2

    def gap(rate: float) -> float:
        return float(np.max(c[:half] - rate * t[:half]) - np.max(c[half:] - rate * t[half:]))

    lo, hi = 0.0, max(1.0, (c[-1] - c[0]) / t[-1])
    while gap(hi) < 0:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gap(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)
