"""LiDAR front end throughput on analytic scans, as multiples of the 10 Hz scan rate.

A 6 × 7 m room with five cylinders (robot 2's 12 cm post, landmark posts, one against a wall),
three cylinder classes, σ_r = 2 cm; 787 beams (Boost/Sensitivity) and 394 beams (Express).
"""

from __future__ import annotations

import math
import time

import numpy as np

from dcl_hil.estimator.frontend import CylinderClass, CylinderDetector, FrontEndConfig
from tests.synthetic_scans import Floorplan, synthetic_scan

SCAN_PERIOD = 0.1


def run() -> dict[str, float]:
    rng = np.random.default_rng(0)
    world = Floorplan.room(
        6,
        7,
        [(4.5, 3.9, 0.06), (3.8, 2.6, 0.05), (5.0, 4.7, 0.1), (1.0, 1.0, 0.05), (5.85, 2.0, 0.06)],
    )
    classes = (
        CylinderClass("robot", 0.06),
        CylinderClass("post", 0.05),
        CylinderClass("pillar", 0.10),
    )
    detector = CylinderDetector(FrontEndConfig(cylinders=classes))
    out = {}
    for beams in (787, 394):
        scans = [
            synthetic_scan(world, (3.0, 3.5, 0.3), rng, step=math.radians(360 / beams))
            for _ in range(200)
        ]
        detector.detect(scans[0])  # warm-up
        started = time.perf_counter()
        for scan in scans:
            detector.detect(scan)
        per_scan = (time.perf_counter() - started) / len(scans)
        out[f"frontend_realtime_factor_{beams}_beams"] = SCAN_PERIOD / per_scan
    return out
