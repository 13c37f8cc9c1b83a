"""Scan assembly: cut a stream of `Nodes` batches into `dcl_hil.samples.Scan` revolutions."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from dcl_hil.drivers.rplidar._nodes import Nodes, materialize
from dcl_hil.samples import Scan

MAX_REVOLUTION = 1 << 15  # nodes; an A2 turns 16 000 samples/s at 5 Hz into 3 200


class ScanAssembler:
    """Cuts a node stream into revolutions with the SDK's sync-flag rule.

    A node with sync bit 0 set opens a revolution; the nodes gathered before it are published as
    a `Scan` only if they themselves began with a sync node (so the partial first revolution is
    dropped, as in the SDK's `_cachescandata`). A `Nodes` batch with `restart` set (S = 1
    capsule) drops the partial revolution, and so does one grown past `MAX_REVOLUTION` nodes
    (a stream that never flags a revolution). Angles become REP 103 (CCW, radians in [-π, π)),
    ranges metres (0 = no return); quality stays in the HQ convention (standard nodes: q << 2).

    Every node pushed is published in a scan, still buffered, or counted in `dropped` by reason
    (partial: before the first revolution; too_few: under `min_points`; restart; overflow).
    """

    def __init__(self, mode: str = "", min_points: int = 5) -> None:
        self.mode = mode
        self.min_points = min_points
        self._parts: list[tuple[Nodes, int, int]] = []  # (batch, first, stop) node slices
        self.buffered = 0  # nodes in `_parts`
        self._open = False  # the buffered partial began with a sync node
        self._rejected = 0
        self.scans_dropped = 0
        self.nodes_pushed = 0
        self.nodes_published = 0
        self.dropped: Counter[str] = Counter()

    def clear(self, reason: str = "restart") -> None:
        """Drop the partial revolution (its nodes count as dropped for `reason`)."""
        if self.buffered:
            self.dropped[reason] += self.buffered
        self._parts.clear()
        self.buffered = 0
        self._open = False
        self._rejected = 0

    def push(self, nodes: Nodes) -> list[Scan]:
        if nodes.restart:
            self.clear()
        self.nodes_pushed += len(nodes)
        self._rejected += nodes.rejected_bytes
        out: list[Scan] = []
        prev = 0
        for s in nodes.starts:
            self._hold(nodes, prev, s)
            scan = self._finish()
            if scan is not None:
                out.append(scan)
            self._open = True
            prev = s
        self._hold(nodes, prev, len(nodes))
        if self.buffered > MAX_REVOLUTION:
            self.clear("overflow")
        return out

    def _hold(self, nodes: Nodes, first: int, stop: int) -> None:
        if stop > first:
            self._parts.append((nodes, first, stop))
            self.buffered += stop - first

    def _finish(self) -> Scan | None:
        parts, was_open, rejected, count = self._parts, self._open, self._rejected, self.buffered
        self._parts, self._rejected, self.buffered = [], 0, 0
        if not parts:
            return None
        if not was_open:
            self.dropped["partial"] += count
            return None
        if count < self.min_points:
            self.dropped["too_few"] += count
            self.scans_dropped += 1
            return None
        self.nodes_published += count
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
