"""Scan assembly: cut a stream of `Nodes` batches into `dcl_hil.samples.Scan` revolutions."""

from __future__ import annotations

import math

import numpy as np

from dcl_hil.drivers.rplidar._nodes import Nodes, materialize
from dcl_hil.samples import Scan


class ScanAssembler:
    """Cuts a node stream into revolutions with the SDK's sync-flag rule.

    A node with sync bit 0 set opens a revolution; the nodes gathered before it are published as
    a `Scan` only if they themselves began with a sync node (so the partial first revolution is
    dropped, as in the SDK's `_cachescandata`). A `Nodes` batch with `restart` set (S = 1
    capsule) drops the partial revolution. Angles become REP 103 (CCW, radians in [-π, π)),
    ranges metres (0 = no return); quality stays in the HQ convention (standard nodes: q << 2).
    """

    def __init__(self, mode: str = "", min_points: int = 5) -> None:
        self.mode = mode
        self.min_points = min_points
        self._parts: list[tuple[Nodes, int, int]] = []  # (batch, first, stop) node slices
        self._open = False  # the buffered partial began with a sync node
        self._rejected = 0
        self.scans_dropped = 0

    def clear(self) -> None:
        self._parts.clear()
        self._open = False
        self._rejected = 0

    def push(self, nodes: Nodes) -> list[Scan]:
        if nodes.restart:
            self.clear()
        self._rejected += nodes.rejected_bytes
        out: list[Scan] = []
        prev = 0
        for s in nodes.starts:
            if s > prev:
                self._parts.append((nodes, prev, s))
            scan = self._finish()
            if scan is not None:
                out.append(scan)
            self._open = True
            prev = s
        if prev < len(nodes):
            self._parts.append((nodes, prev, len(nodes)))
        return out

    def _finish(self) -> Scan | None:
        parts, was_open, rejected = self._parts, self._open, self._rejected
        self._parts, self._rejected = [], 0
        if not parts or not was_open:
            return None
        if sum(b - a for _, a, b in parts) < self.min_points:
            self.scans_dropped += 1
            return None
        materialize([nodes for nodes, _, _ in parts])
        quality, angle_q14, dist_q2, t = (
            np.concatenate([getattr(nodes, name)[a:b] for nodes, a, b in parts])
            for name in ("quality", "angle_z_q14", "dist_mm_q2", "t")
        )
        cw = angle_q14 * (math.pi / 2 / 16384.0)
        angle = (math.pi - cw) % (2 * math.pi) - math.pi
        return Scan(
            stamp=float(t[-1]),
            angle=angle,
            range=dist_q2 / 4000.0,
            quality=quality.astype(np.int64),
            t=t.astype(float),
            mode=self.mode,
            rejected_bytes=rejected,
        )
