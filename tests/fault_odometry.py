"""What odometry makes of a driver's samples across faults: the distance it sums and the
intervals it re-baselined over (whose distance it does not count)."""

from __future__ import annotations

import itertools

from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY, count_delta


def integrate(samples, side: str = "left") -> tuple[int, list[tuple[float, float]]]:
    """`side`'s distance in counts as odometry sums it, and the (from, to) latch times of each
    re-baseline after the first sample."""
    total, gaps = 0, []
    for a, b in itertools.pairwise(samples):
        if b.flags & DISCONTINUITY:
            gaps.append((a.device_time, b.device_time))
        else:
            total += count_delta(getattr(b, side), getattr(a, side), b.counter_bits)
    return total, gaps
