"""The protocol's one checksum: XOR of bytes (request frames §2.1, capsules §5.1)."""

from __future__ import annotations

import numpy as np


def prefix_xor(data: np.ndarray) -> np.ndarray:
    """p with p[i] = XOR of data[:i] (uint8, one longer than `data`): the XOR of data[a:b] is
    p[b] ^ p[a]. One pass over `data` however many spans are asked for, so a decoder can check
    a capsule at every byte position of a buffer in linear time."""
    prefix = np.zeros(len(data) + 1, np.uint8)
    np.bitwise_xor.accumulate(data, out=prefix[1:])
    return prefix


def xor_spans(data: np.ndarray, starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """XOR of data[starts[i]:stops[i]] for every i (uint8), through one `prefix_xor`."""
    prefix = prefix_xor(data)
    return prefix[stops] ^ prefix[starts]


def checksum(data: bytes) -> int:
    """XOR of all bytes."""
    if not data:
        return 0
    arr = np.frombuffer(bytes(data), np.uint8)
    return int(xor_spans(arr, np.zeros(1, np.intp), np.full(1, len(arr)))[0])
