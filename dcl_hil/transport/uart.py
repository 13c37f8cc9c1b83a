"""UART line facts: how long a byte takes, and what a receiver at the wrong baud rate reads.

A real device answered at the wrong rate produces garbage, not silence. Rather than inventing
garbage, `resample` runs the receiver's sampling over the sender's bit stream (8N1, LSB first,
start bit 0, stop bit 1), so the bytes a mismatched host reads are the ones hardware would give.

The receiver is modelled as a clock stepping a quarter of its bit time at a time, its position in
sender bits accumulated in floats (`t += step`). That loop costs a Python iteration per step
(O(bits × receiver/sender rate)), far too slow in real time, so `resample` jumps straight over
each run of equal line levels instead: within one binary exponent of `t` the accumulated steps
advance by one constant increment (`_first_at_least`), so every position it lands on, and hence
every byte, is exactly the one the stepping loop would reach. The per-byte work left is the edge
chain (each frame starts where the previous one let go); the sampling is one numpy pass.
"""

from __future__ import annotations

import math

import numpy as np

BITS_PER_BYTE_8N1 = 10


def byte_time(baudrate: float, bits_per_byte: int = BITS_PER_BYTE_8N1) -> float:
    """Seconds one byte occupies the line."""
    return bits_per_byte / float(baudrate)


def _bit_stream(data: bytes) -> np.ndarray:
    """8N1 line levels for `data`, one entry per bit, sent back to back."""
    raw = np.frombuffer(bytes(data), dtype=np.uint8)
    bits = np.unpackbits(raw[:, None], axis=1, bitorder="little")
    frame = np.concatenate(
        [np.zeros((len(raw), 1), np.uint8), bits, np.ones((len(raw), 1), np.uint8)], axis=1
    )
    return frame.ravel()


def _next_index(mask: np.ndarray) -> np.ndarray:
    """For each bit index i, the first j >= i where `mask` holds (len(mask) if none)."""
    n = len(mask)
    where = np.where(mask, np.arange(n), n)
    return np.minimum.accumulate(where[::-1])[::-1]


def _first_at_least(
    t: float, step: float, bound: float, grid: dict[int, tuple[float, float]]
) -> float:
    """First of `t`, `t + step`, `(t + step) + step`, … (float sums, as a loop makes them) >= bound.

    Once two sums have landed in one binade [top / 2, top), every further sum below `top` rounds
    by the same increment `d` (a step that rounds as a tie always lands on an even mantissa, from
    which the increment is fixed), so `t + j * d` is exact there and the first `j` reaching `bound`
    is found arithmetically. `grid` caches (d, top) per binary exponent.
    """
    while t < bound:
        t += step
        if t >= bound:
            break
        exponent = math.frexp(t)[1]
        if exponent not in grid:
            base, top = math.ldexp(1.0, exponent - 1), math.ldexp(1.0, exponent)
            grid[exponent] = ((base + step) - base, top)
        d, top = grid[exponent]
        t2 = t + step  # a sum inside the binade: on an even mantissa if the step rounds as a tie
        if t2 >= bound or t2 + d >= top:  # done, or about to leave the binade: step plainly
            t = t2
            continue
        t = t2
        landing = t + math.ceil((bound - t) / d) * d
        if landing < top:
            return landing
        t += (math.ceil((top - t) / d) - 1) * d  # last sum below top; then step across it plainly
    return t


def resample(data: bytes, sender_baud: float, receiver_baud: float) -> bytes:
    """Bytes a UART at `receiver_baud` decodes from `data` sent at `sender_baud` (idle line around).

    Equal rates return `data` unchanged. The receiver waits for a falling edge, samples each bit at
    its centre and delivers the byte whatever the stop bit (a framing error still yields a byte on
    Linux ttys unless PARMRK/INPCK are set).
    """
    if not data or sender_baud == receiver_baud:
        return bytes(data)
    levels = _bit_stream(data)
    ratio = sender_baud / receiver_baud  # sender bits per receiver bit
    n = len(levels)
    next_zero = _next_index(levels == 0).tolist()
    next_one = _next_index(levels == 1).tolist()
    line = levels.tolist()
    step = ratio / 4.0  # edge search resolution, in sender bits
    half, stop = 0.5 * ratio, 9.5 * ratio

    starts: list[float] = []
    grid: dict[int, tuple[float, float]] = {}
    t = 0.0
    while t < n:
        k = int(t)
        if line[k] == 1:  # idle or a 1 bit: on to the first position inside the next 0 run
            if next_zero[k] >= n:
                break
            t = _first_at_least(t, step, next_zero[k], grid)
            continue
        middle = int(t + half)
        if middle >= n or line[middle] != 0:  # glitch, not a start bit
            t += step
            continue
        starts.append(t)
        t += stop  # middle of the stop bit; then hunt for the next edge
        while t < n and line[int(t)] == 0:
            t = _first_at_least(t, step, next_one[int(t)], grid)
    if not starts:
        return b""
    offsets = np.array([(1.5 + bit) * ratio for bit in range(8)])
    at = (np.array(starts)[:, None] + offsets).astype(np.int64)
    bits = np.where(at < n, levels[np.minimum(at, n - 1)], 1).astype(np.uint8)
    return np.packbits(bits, axis=1, bitorder="little").tobytes()
