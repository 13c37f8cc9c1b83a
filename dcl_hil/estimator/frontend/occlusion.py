"""Occlusion flags at ABD breakpoints (reference §6.1).

At a break between the end of segment A and the start of segment B, the farther side is the one
that may be cut short by the nearer object. A cylinder arc with an occluded end is truncated and
biases the fit, so the pipeline rejects it (or inflates its covariance) and counts it.
"""

from __future__ import annotations

import numpy as np

from dcl_hil.estimator.frontend.abd import Segmentation


def occluded_ends(seg: Segmentation) -> tuple[np.ndarray, np.ndarray]:
    """(start_occluded, end_occluded) per segment."""
    n = len(seg.range)
    if n == 0:
        empty = np.zeros(0, dtype=bool)
        return empty, empty
    first = seg.start
    last = seg.stop - 1
    before = (first - 1) % n
    after = seg.stop % n
    start_occ = seg.split_before & (seg.range[first] > seg.range[before])
    end_occ = seg.split_after & (seg.range[last] > seg.range[after])
    return start_occ, end_occ
