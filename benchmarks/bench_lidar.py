"""RPLIDAR decoding speed against the third-party parsers, on one recorded byte stream.

Streams are recorded from the A2M8 mock (10 s of Standard nodes, 10 s of Sensitivity ultra
capsules). Our `Decoder.feed` gets them in 4096-byte reads (a pty-sized chunk), all layers
included (resync checks, HQ conversion, per-node times); the `rplidar` package's node parser
(`rplidar._process_scan`, one call per 5-byte node) and `pyrplidar`'s ultra-capsule parser
(`PyRPlidarScanUltraCapsule` + `_parse_capsule` per capsule pair) get the same bytes.
The polled figures feed the Sensitivity stream as a node's poll loop at 100 Hz and 10 Hz gets
it (115 and 1152 bytes per poll) through `Decoder.feed` and `ScanAssembler.push`: simulated
seconds per CPU second, so 1e6 / (100 · figure) is the CPU µs per 100 Hz poll.
Figures are ratios of times measured here, side by side (see `side_by_side`).
"""

from __future__ import annotations

import time

import rplidar
from pyrplidar_protocol import PyRPlidarScanUltraCapsule

from dcl_hil.drivers.rplidar import protocol as P
from firmware_mocks.analytic_sources import RectangularRoom
from firmware_mocks.rplidar_a2 import RplidarA2

LINE_RATE = 11520.0  # bytes/s at 115200 8N1
CHUNK = 4096


def record(frame: bytes, seconds: float) -> tuple[bytes, float]:
    """(stream after the descriptor, CPU seconds the mock took to produce it)."""
    dev = RplidarA2(RectangularRoom(6.0, 4.0, (2.5, 1.5, 0.3)), initial_pwm=660)
    dev.transmit(2.0)  # motor at speed
    dev.receive(frame, 2.0)
    out = bytearray()
    t, started = 2.0, time.perf_counter()
    while t < 2.0 + seconds:
        t += 1.0 / 240.0  # one physics step
        for _, data in dev.transmit(t):
            out += data
    return bytes(out[7:]), time.perf_counter() - started


def side_by_side(a, b, rounds: int = 2, repeats: int = 4) -> tuple[float, float]:
    """Best times of `a` and `b`, run in alternating blocks of `repeats` (timeit style), so
    load on the shared machine hits both alike and each is timed as it runs in steady state."""
    best = [float("inf"), float("inf")]
    for _ in range(rounds):
        for i, fn in enumerate((a, b)):
            for _ in range(repeats):
                started = time.perf_counter()
                fn()
                best[i] = min(best[i], time.perf_counter() - started)
    return best[0], best[1]


def ours(kind: int, body: bytes):
    stream = P.encode_stream_descriptor(kind) + body

    def run() -> None:
        dec = P.Decoder()
        for i in range(0, len(stream), CHUNK):
            dec.feed(stream[i : i + CHUNK], i * 1e-4)
        if dec.rejected_total:
            raise RuntimeError(f"benchmark stream did not decode cleanly: {dec.rejected}")

    return run


def polled(kind: int, body: bytes, rate_hz: float):
    """A node's poll loop: the stream fed as `rate_hz` polls deliver it (11 520 B/s / rate bytes
    each), decoded and cut into scans, as `RPLidar.poll` does on every host step."""
    stream = P.encode_stream_descriptor(kind) + body
    chunk = round(LINE_RATE / rate_hz)

    def run() -> None:
        dec, asm = P.Decoder(), P.ScanAssembler()
        scans = 0
        for k, i in enumerate(range(0, len(stream), chunk)):
            for event in dec.feed(stream[i : i + chunk], k / rate_hz):
                if isinstance(event, P.Nodes):
                    scans += len(asm.push(event))
        if dec.rejected_total or not scans:
            raise RuntimeError(f"benchmark stream did not decode cleanly: {dec.rejected}")

    return run


def best_of(fn, repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - started)
    return best


def lockstep_cpu(seconds: float = 5.0) -> float:
    """CPU seconds for `seconds` of simulated Sensitivity scanning through the whole protocol
    path in lockstep: mock `transmit` at 240 Hz, timed wire, `RPLidar.poll` on a `WirePort`."""
    from dcl_hil.drivers.rplidar import RPLidar
    from dcl_hil.transport.lockstep import lockstep_port

    dev = RplidarA2(RectangularRoom(6.0, 4.0, (2.5, 1.5, 0.3)), initial_pwm=660)
    port = lockstep_port(dev, step=1.0 / 240.0)
    clock = port.clock
    lidar = RPLidar(port)
    lidar.start_scan("Sensitivity")
    next(lidar.iter_scans(1))
    started, end = time.perf_counter(), clock.now + seconds
    while clock.now < end:
        clock.advance()
        lidar.poll()
    return time.perf_counter() - started


def run() -> dict[str, float]:
    std, _ = record(P.encode_request(P.Command.SCAN), 10.0)
    ultra, mock_cpu = record(P.encode_express_scan(3), 10.0)
    std = std[: len(std) // 5 * 5]
    ultra = ultra[: len(ultra) // 132 * 132]

    def rplidar_nodes() -> None:
        for i in range(0, len(std), 5):
            rplidar._process_scan(std[i : i + 5])

    def pyrplidar_capsules() -> None:
        prev = PyRPlidarScanUltraCapsule(ultra[:132])
        for i in range(132, len(ultra), 132):
            cur = PyRPlidarScanUltraCapsule(ultra[i : i + 132])
            PyRPlidarScanUltraCapsule._parse_capsule(prev, cur)
            prev = cur

    seconds = len(ultra) / LINE_RATE  # of Sensitivity output
    t_100 = best_of(polled(0x84, ultra, 100.0))
    t_10 = best_of(polled(0x84, ultra, 10.0))
    t_std, t_rplidar = side_by_side(ours(0x81, std), rplidar_nodes)
    t_ultra, t_pyrplidar = side_by_side(ours(0x84, ultra), pyrplidar_capsules)
    rate = min(len(std) / t_std, len(ultra) / t_ultra)
    return {
        "lidar_standard_decode_speedup_vs_rplidar": t_rplidar / t_std,
        "lidar_ultra_decode_speedup_vs_pyrplidar": t_pyrplidar / t_ultra,
        "lidar_decode_bytes_per_s_over_line_rate": rate / LINE_RATE,
        "lidar_sensitivity_polled_100hz_sim_s_per_cpu_s": seconds / t_100,
        "lidar_sensitivity_polled_10hz_sim_s_per_cpu_s": seconds / t_10,
        "lidar_mock_sensitivity_sim_s_per_cpu_s": 10.0 / mock_cpu,
        "lidar_lockstep_sim_s_per_cpu_s": 5.0 / lockstep_cpu(5.0),
    }
