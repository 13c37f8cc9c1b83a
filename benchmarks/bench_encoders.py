"""Encoder figures: MD49 poll latency over a real-time pty, and CAN decode throughput.

- `md49_poll_latency_over_wire_time`: median wall time from writing `00 25` to holding the decoded
  sample, for the MD49 driver on the pty of a `SerialEndpoint` serving `MD49Board` in real time,
  divided by the 10-byte wire time at 38400 8N1 (2.604 ms). The board keeps its default 1 ms
  turnaround (the real one is undocumented, [OPEN]); the service loop runs every 0.2 ms. The pty
  delivers the 2 request bytes at once, so the reply's 8 paced bytes + turnaround dominate.
- `can_decode_frames_per_s`: WHEEL_TICKS/WHEEL_STATUS frames per second through
  `CanWheelEncoder.feed` (cantools decode + seq/discontinuity logic), one core.
"""

from __future__ import annotations

import statistics
import threading
import time

from dcl_hil.drivers.encoder import can_codec
from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint
from dcl_hil.transport.uart import byte_time
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.md49 import MD49Board

POLLS = 60
FRAMES = 30_000


def md49_latency() -> float:
    board = MD49Board(AnalyticWheels.from_rim_speeds(0.3, 0.3))
    endpoint = SerialEndpoint(board, pty=True, rfc2217_port=None)
    loop = RealtimeLoop(period=0.2e-3)
    loop.add(endpoint.service)
    thread = threading.Thread(target=loop.run, kwargs={"duration": 60}, daemon=True)
    thread.start()
    latencies = []
    try:
        with MD49(endpoint.endpoints["pty"], timeout=0.1) as md49:
            md49.read_encoders()  # warm-up: client connected, wire cleared
            for _ in range(POLLS):
                t0 = time.perf_counter()
                md49.read_encoders()
                latencies.append(time.perf_counter() - t0)
                time.sleep(0.01)
    finally:
        loop.stop()
        thread.join(timeout=5)
        endpoint.close()
    return statistics.median(latencies) / (10 * byte_time(38400))


def can_throughput() -> float:
    frames = []
    for k in range(FRAMES):
        t = k / 6.0
        if k % 6 == 0:
            frames.append(can_codec.encode_status(k * 167, 0, 24.0, k // 6, timestamp=t))
        frames.append(can_codec.encode_ticks(k * 300, -k * 150, k, 0.5e-3, timestamp=t + 1e-3))
    driver = CanWheelEncoder(bus=None)  # type: ignore[arg-type]
    feed = driver.feed
    t0 = time.perf_counter()
    for msg in frames:
        feed(msg)
    elapsed = time.perf_counter() - t0
    assert driver.samples_out == FRAMES and driver.lost == 0
    return len(frames) / elapsed


def run() -> dict[str, float]:
    return {
        "md49_poll_latency_over_wire_time": md49_latency(),
        "can_decode_frames_per_s": can_throughput(),
    }
