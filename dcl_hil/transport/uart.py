"""UART line facts: how long a byte takes, and what a receiver at the wrong baud rate reads.

A real device answered at the wrong rate produces garbage, not silence. Rather than inventing
garbage, `resample` runs the receiver's sampling over the sender's bit stream (8N1, LSB first,
start bit 0, stop bit 1), so the bytes a mismatched host reads are the ones hardware would give.
"""

from __future__ import annotations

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

    def level(t_bits: float) -> int:
        k = int(t_bits)
        return int(levels[k]) if 0 <= k < n else 1

    out = bytearray()
    t = 0.0
    step = ratio / 4.0  # edge search resolution, in sender bits
    while t < n:
        if level(t) == 1:
            t += step
            continue
        if level(t + 0.5 * ratio) != 0:  # glitch, not a start bit
            t += step
            continue
        value = 0
        for bit in range(8):
            value |= level(t + (1.5 + bit) * ratio) << bit
        out.append(value)
        t += 9.5 * ratio  # middle of the stop bit; then hunt for the next edge
        while t < n and level(t) == 0:
            t += step
    return bytes(out)
