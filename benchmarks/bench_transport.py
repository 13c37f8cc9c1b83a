"""Transport figures: what serving a client at the wrong baud rate costs the real-time loop.

- `uart_resample_921600_from_115200_over_real_time`: wall time `uart.resample` takes to turn one
  second of random device output at 115200 8N1 into what a client at 921600 reads, divided by
  that second (1.0 = the loop spends all its time resampling for that one client).
- `uart_resample_256000_from_115200_over_real_time`: the same for a client at 256000 (a common
  RPLIDAR setting).
Both are the best of 3 runs.
"""

from __future__ import annotations

import time

import numpy as np

from dcl_hil.transport.uart import byte_time, resample

SENDER = 115200
REPEATS = 3


def over_real_time(receiver: int) -> float:
    count = int(1.0 / byte_time(SENDER))
    data = bytes(np.random.default_rng(0).integers(0, 256, count, dtype=np.uint8))
    best = float("inf")
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        resample(data, SENDER, receiver)
        best = min(best, time.perf_counter() - t0)
    return best / (count * byte_time(SENDER))


def run() -> dict[str, float]:
    return {
        "uart_resample_921600_from_115200_over_real_time": over_real_time(921600),
        "uart_resample_256000_from_115200_over_real_time": over_real_time(256000),
    }
