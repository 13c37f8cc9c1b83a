"""A minimal MD49 host for bench tests: polls GET ENCODERS like a driver and integrates odometry."""

from __future__ import annotations

import itertools
import math
import struct

import numpy as np

GET_ENCODERS = b"\x00\x25"


def poll_encoders(bench, robot: str, duration: float, rate_hz: float = 6.0) -> np.ndarray:
    """Rows (t_reply, left_count, right_count) polled over the MD49 port for `duration` seconds."""
    port = bench.ports[robot]["md49"]
    port.timeout = 0.05
    rows, t_next = [], 0.0
    while bench.now < duration - 1e-9:
        if bench.now >= t_next - 1e-9:
            port.reset_input_buffer()
            port.write(GET_ENCODERS)
            reply = port.read(8)
            assert len(reply) == 8, f"short MD49 reply {reply!r}"
            rows.append((port.last_arrival_time(), *struct.unpack(">ii", reply)))
            t_next += 1.0 / rate_hz
        bench.step()
    return np.array(rows, float)


def integrate(rows: np.ndarray, pose0, r_left: float, r_right: float, track: float, cpr: int):
    """Exact-arc dead reckoning from cumulative counts; returns the pose after each sample."""
    x, y, th = pose0
    out = [(x, y, th)]
    for (_, l0, r0), (_, l1, r1) in itertools.pairwise(rows):
        dl = (l1 - l0) * 2 * math.pi / cpr * r_left
        dr = (r1 - r0) * 2 * math.pi / cpr * r_right
        ds, dth = (dl + dr) / 2, (dr - dl) / track
        if abs(dth) > 1e-9:
            x += ds / dth * (math.sin(th + dth) - math.sin(th))
            y -= ds / dth * (math.cos(th + dth) - math.cos(th))
        else:
            x += ds * math.cos(th)
            y += ds * math.sin(th)
        th += dth
        out.append((x, y, th))
    return np.array(out)
