"""RPLIDAR `Decoder.feed` on hostile input, against valid capsules, in one run.

Each input is 1 MiB fed as one chunk, after the descriptor that makes it adversarial:
repeated sync pairs `A5 5A` (while hunting a descriptor, and inside node, express and ultra
streams), repeated `A0 50` (capsule sync nibbles) inside express and ultra streams, random bytes
(hunting and inside each stream), and bogus descriptors (`A5 5A` + random length, mode, type).
`lidar_decode_adversarial_over_valid_throughput` is the worst of their throughputs over that of
1 MiB of valid ultra capsules (Sensitivity, the typical mode) decoded the same way; the decoder
is linear on any input when this stays well above zero as inputs grow.
`lidar_decode_peak_buffered_bytes` is the most any of these decoders held at once.
`lidar_lazy_nodes_speedup_polled_100hz`: a 100 Hz poll loop over a recorded Sensitivity stream
(`Decoder.feed` + `ScanAssembler.push`) with `Nodes` decoded lazily, as they are, against the
same loop reading every batch's columns as it arrives (what an eagerly decoded value costs).
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.bench_lidar import LINE_RATE, record
from dcl_hil.drivers.rplidar import protocol as P

MIB = 1 << 20


def _stream(kind: int | None) -> bytes:
    return b"" if kind is None else P.encode_stream_descriptor(kind)


def inputs(rng: np.random.Generator) -> dict[str, tuple[int | None, bytes]]:
    """name -> (stream answer type to open first, or None to hunt; 1 MiB of input)."""
    random = rng.integers(0, 256, MIB, dtype=np.uint8).tobytes()
    words = rng.integers(0, 1 << 32, MIB // 7, dtype=np.uint64).astype("<u4")
    bogus = np.zeros((MIB // 7, 7), np.uint8)
    bogus[:, 0], bogus[:, 1] = P.SYNC, P.SYNC2
    bogus[:, 2:6] = words.view(np.uint8).reshape(-1, 4)
    bogus[:, 6] = rng.integers(0, 256, MIB // 7)
    out: dict[str, tuple[int | None, bytes]] = {
        "sync_pairs_hunt": (None, b"\xa5\x5a" * (MIB // 2)),
        "random_hunt": (None, random),
        "bogus_descriptors": (None, bogus.tobytes()),
    }
    for name, kind in (("nodes", 0x81), ("express", 0x82), ("ultra", 0x84)):
        out[f"sync_pairs_{name}"] = (kind, b"\xa5\x5a" * (MIB // 2))
        out[f"random_{name}"] = (kind, random)
        if kind != 0x81:
            out[f"a0_50_{name}"] = (kind, b"\xa0\x50" * (MIB // 2))
    return out


def valid_ultra(rng: np.random.Generator) -> bytes:
    n = MIB // P.ULTRA_CAPSULE_LEN
    start = (np.arange(n) * (12 * 64) + 5000) % P.Q6_FULL
    d = rng.integers(300, 8000, (n, 96))
    return P.encode_ultra_capsules(start, np.zeros(n, int), d, np.roll(d[:, 0], -1))


def decode_seconds(kind: int | None, data: bytes, repeats: int = 2) -> tuple[float, int]:
    """(best seconds to feed `data` as one chunk, peak bytes buffered)."""
    best, peak = float("inf"), 0
    for _ in range(repeats):
        dec = P.Decoder()
        dec.feed(_stream(kind), 0.0)
        started = time.perf_counter()
        dec.feed(data, 1.0)
        best = min(best, time.perf_counter() - started)
        if dec.bytes_fed != dec.bytes_decoded + dec.rejected_total + dec.buffered:
            raise RuntimeError(f"bytes unaccounted for: {dec.rejected}")
        peak = max(peak, dec.peak_buffered)
    return best, peak


def polled_seconds(stream: bytes, eager: bool, rate_hz: float = 100.0) -> float:
    chunk = round(LINE_RATE / rate_hz)
    best = float("inf")
    for _ in range(3):
        dec, asm = P.Decoder(), P.ScanAssembler()
        started = time.perf_counter()
        for k, i in enumerate(range(0, len(stream), chunk)):
            for event in dec.feed(stream[i : i + chunk], k / rate_hz):
                if isinstance(event, P.Nodes):
                    if eager:
                        event.t  # noqa: B018 (decodes the batch now)
                    asm.push(event)
        best = min(best, time.perf_counter() - started)
    return best


def run() -> dict[str, float]:
    rng = np.random.default_rng(12)
    valid = valid_ultra(rng)
    t_valid, peak = decode_seconds(0x84, valid)
    worst = float("inf")
    for kind, data in inputs(rng).values():
        seconds, held = decode_seconds(kind, data)
        worst = min(worst, len(data) / seconds)
        peak = max(peak, held)
    body, _ = record(P.encode_express_scan(3), 10.0)
    stream = P.encode_stream_descriptor(0x84) + body[: len(body) // 132 * 132]
    lazy, eager = polled_seconds(stream, False), polled_seconds(stream, True)
    return {
        "lidar_decode_adversarial_over_valid_throughput": worst / (len(valid) / t_valid),
        "lidar_decode_peak_buffered_bytes": float(peak),
        "lidar_lazy_nodes_speedup_polled_100hz": eager / lazy,
    }
