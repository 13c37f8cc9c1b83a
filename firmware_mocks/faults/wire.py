"""Wire faults on a byte stream: what a flaky cable, a noisy line or a hung adapter does.

Pure functions of (bytes, fault generators): each draws one number per byte in stream order, so
the result does not depend on how the stream is cut into chunks (see `timeline`).
"""

from __future__ import annotations

import numpy as np

from firmware_mocks.faults.timeline import ActiveFault


def corrupt(data: np.ndarray, fault: ActiveFault) -> tuple[np.ndarray, int]:
    """Each byte replaced by another value with probability `rate`; (bytes, how many)."""
    hit = fault.draw.random(len(data)) < fault.fault.params["rate"]
    n = int(hit.sum())
    if n:
        data = data.copy()
        data[hit] ^= fault.value.integers(1, 256, n, dtype=np.uint8)
    return data, n


def drop(data: np.ndarray, fault: ActiveFault) -> tuple[np.ndarray, int]:
    """Each byte lost with probability `rate`; (bytes left, how many lost)."""
    lost = fault.draw.random(len(data)) < fault.fault.params["rate"]
    n = int(lost.sum())
    return (data[~lost], n) if n else (data, 0)


def insert(data: np.ndarray, fault: ActiveFault) -> tuple[np.ndarray, int]:
    """A random byte after each byte with probability `rate`; (bytes, how many inserted)."""
    after = np.flatnonzero(fault.draw.random(len(data)) < fault.fault.params["rate"])
    if not after.size:
        return data, 0
    extra = fault.value.integers(0, 256, after.size, dtype=np.uint8)
    return np.insert(data, after + 1, extra), int(after.size)


def garbage(fault: ActiveFault) -> bytes:
    """A `burst`: `length` random bytes."""
    return fault.value.integers(0, 256, int(fault.fault.params["length"]), dtype=np.uint8).tobytes()


PER_BYTE = {"corrupt": corrupt, "drop": drop, "insert": insert}
COUNTER = {"corrupt": "corrupted_bytes", "drop": "dropped_bytes", "insert": "inserted_bytes"}
