"""`uart.resample` is the plain sampling loop, byte for byte, at a cost independent of the rates."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from work_count import python_lines

from dcl_hil.transport import uart
from dcl_hil.transport.uart import resample

COMMON_BAUDS = (1200, 9600, 19200, 38400, 57600, 115200, 128000, 230400, 256000, 460800, 921600)


def reference_resample(data: bytes, sender_baud: float, receiver_baud: float) -> bytes:
    """The receiver stepped a quarter bit at a time (the implementation `resample` replaced)."""
    if not data or sender_baud == receiver_baud:
        return bytes(data)
    raw = np.frombuffer(bytes(data), dtype=np.uint8)
    bits = np.unpackbits(raw[:, None], axis=1, bitorder="little")
    frames = [np.zeros((len(raw), 1), np.uint8), bits, np.ones((len(raw), 1), np.uint8)]
    levels = np.concatenate(frames, axis=1).ravel()
    ratio = sender_baud / receiver_baud
    n = len(levels)

    def level(t_bits: float) -> int:
        k = int(t_bits)
        return int(levels[k]) if 0 <= k < n else 1

    out = bytearray()
    t = 0.0
    step = ratio / 4.0
    while t < n:
        if level(t) == 1:
            t += step
            continue
        if level(t + 0.5 * ratio) != 0:
            t += step
            continue
        value = 0
        for bit in range(8):
            value |= level(t + (1.5 + bit) * ratio) << bit
        out.append(value)
        t += 9.5 * ratio
        while t < n and level(t) == 0:
            t += step
    return bytes(out)


bauds = st.one_of(st.sampled_from(COMMON_BAUDS), st.floats(min_value=300.0, max_value=3e6))


@settings(max_examples=200, deadline=None)
@given(data=st.binary(min_size=1, max_size=48), sender=bauds, receiver=bauds)
def test_resample_matches_the_stepping_receiver(data, sender, receiver):
    assume(sender / receiver >= 1 / 20)  # keeps the reference loop quick
    assert resample(data, sender, receiver) == reference_resample(data, sender, receiver)


@settings(max_examples=300, deadline=None)
@given(
    start=st.floats(min_value=0.0, max_value=5000.0),
    step=st.floats(min_value=1e-3, max_value=50.0),
    span=st.floats(min_value=0.0, max_value=3000.0),
)
def test_first_at_least_lands_where_plain_steps_land(start, step, span):
    bound = float(int(start + span) + 1)
    assume((bound - start) / step < 20_000)
    t = start
    while t < bound:
        t += step
    assert uart._first_at_least(start, step, bound, {}) == t


def test_resample_work_does_not_grow_with_the_receiver_rate():
    data = bytes(np.random.default_rng(7).integers(0, 256, 200, dtype=np.uint8))
    at_2x = python_lines(uart, resample, data, 115200, 230400)
    at_8x = python_lines(uart, resample, data, 115200, 921600)
    # the stepping loop ran ~4 lines per receiver quarter-bit, ~1 300 per byte at 8x
    assert at_8x < 150 * len(data)
    assert at_8x < 3 * at_2x
