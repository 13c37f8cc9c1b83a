"""`Nodes`: a batch of measurement nodes, decoded on first access.

The stream decoder builds batches; the scan assembler reads their columns once per revolution,
and `materialize` decodes every pending batch of one capsule chain in one vectorized call.
"""

from __future__ import annotations

import numpy as np

from dcl_hil.drivers.rplidar._constants import CAPSULE_LEN, SAMPLES_PER_RECORD
from dcl_hil.drivers.rplidar._records import decode_capsule_pairs, decode_ultra_pairs


class Nodes:
    """A batch of measurement nodes in the HQ convention, with per-node host times.

    Columns: `sync_flag`, `quality`, `angle_z_q14`, `dist_mm_q2` and `t` (equal-length arrays).
    `restart` asks the assembler to drop its partial revolution first (an S = 1 capsule, §5.1).
    `rejected_bytes` is how many bytes the decoder rejected since the previous batch.
    `records` are the validated wire records these nodes come from: a `NODE_DTYPE` array for
    standard nodes (0x81), or an (M, 84 | 132) uint8 array of the legacy (0x82) or ultra (0x84)
    capsules whose nodes these are (each decoded with the capsule that followed it).
    `starts` lists the nodes with sync bit 0 set (where a revolution begins).

    Small capsule batches (a few capsules, as a fast poll loop gets them) are decoded lazily: the
    stream decoder only finds where revolutions start, and the columns are decoded on first
    access, for all the pending batches of one capsule chain in one vectorized call (the
    assembler does that once per revolution). Treat a batch as read-only.

    Why not a frozen value decoded at once: `benchmarks/bench_lidar_decode.py` figure
    `lidar_lazy_nodes_speedup_polled_100hz` (a 100 Hz poll loop, lazy against reading every
    batch as it arrives) measured 1.56, 2.27 and 3.13 in three runs on the shared 2-core
    machine: the lazy decode pays for itself; re-measure before changing it.
    """

    __slots__ = (
        "_chain",
        "_cols",
        "_edges",
        "_ends",
        "_n",
        "_pairs",
        "_records",
        "_starts",
        "_t",
        "answer_type",
        "rejected_bytes",
        "restart",
    )

    def __init__(
        self,
        answer_type: int,
        sync_flag: np.ndarray,
        quality: np.ndarray,
        angle_z_q14: np.ndarray,
        dist_mm_q2: np.ndarray,
        t: np.ndarray,
        restart: bool = False,
        rejected_bytes: int = 0,
        records: np.ndarray | None = None,
    ) -> None:
        self.answer_type = answer_type
        self.restart = restart
        self.rejected_bytes = rejected_bytes
        self._cols = (sync_flag, quality, angle_z_q14, dist_mm_q2)
        self._t = t
        self._records = records
        self._n = len(sync_flag)
        self._starts: list[int] | None = None
        self._pairs: np.ndarray | None = None

    @classmethod
    def _lazy(
        cls,
        answer_type: int,
        pairs: np.ndarray,
        edges: list[float],
        ends: list[float],
        starts: list[int],
        chain: tuple[int, int],
        restart: bool,
        rejected_bytes: int,
    ) -> Nodes:
        """Nodes of capsules pairs[:-1], each spread over [edges[i], ends[i]), not yet decoded."""
        self = cls.__new__(cls)
        self.answer_type = answer_type
        self.restart = restart
        self.rejected_bytes = rejected_bytes
        self._cols = None
        self._t = None
        self._records = None
        self._n = (len(pairs) - 1) * SAMPLES_PER_RECORD[answer_type]
        self._starts = starts
        self._pairs, self._edges, self._ends, self._chain = pairs, edges, ends, chain
        return self

    def __len__(self) -> int:
        return self._n

    def _columns(self) -> tuple[np.ndarray, ...]:
        if self._cols is None:
            materialize([self])
        return self._cols

    @property
    def sync_flag(self) -> np.ndarray:
        return self._columns()[0]

    @property
    def quality(self) -> np.ndarray:
        return self._columns()[1]

    @property
    def angle_z_q14(self) -> np.ndarray:
        return self._columns()[2]

    @property
    def dist_mm_q2(self) -> np.ndarray:
        return self._columns()[3]

    @property
    def t(self) -> np.ndarray:
        self._columns()
        return self._t

    @property
    def records(self) -> np.ndarray | None:
        return self._pairs[:-1] if self._pairs is not None else self._records

    @property
    def starts(self) -> list[int]:
        if self._starts is None:
            self._starts = np.flatnonzero(np.asarray(self.sync_flag) & 1).tolist()
        return self._starts


_FRAC = {32: np.arange(32) / 32, 96: np.arange(96) / 96}


def decode_run(
    caps: np.ndarray, edges: np.ndarray, ends: np.ndarray
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """HQ columns and per-node times of capsules caps[:-1] (each spread over [edge, end))."""
    decode = decode_capsule_pairs if caps.shape[1] == CAPSULE_LEN else decode_ultra_pairs
    n = 32 if caps.shape[1] == CAPSULE_LEN else 96
    cols = tuple(c.ravel() for c in decode(caps))
    span = ends - edges
    return cols, (edges[:, None] + _FRAC[n][None, :] * span[:, None]).ravel()


def materialize(batches: list[Nodes]) -> None:
    """Decode the lazy batches among `batches`: consecutive batches of one capsule chain share
    their boundary capsule, so each such group is decoded in one call."""
    group: list[Nodes] = []

    def decode() -> None:
        caps = [b._pairs[:-1] for b in group[:-1]] + [group[-1]._pairs]
        edges = [e for b in group for e in b._edges]
        ends = [e for b in group for e in b._ends]
        cols, times = decode_run(
            caps[0] if len(caps) == 1 else np.concatenate(caps), np.array(edges), np.array(ends)
        )
        off = 0
        for b in group:
            b._cols = tuple(c[off : off + b._n] for c in cols)
            b._t = times[off : off + b._n]
            off += b._n
        group.clear()

    for b in batches:
        if b._cols is not None or (group and b is group[-1]):
            continue
        if group and b._chain != (group[-1]._chain[0], group[-1]._chain[1] + 1):
            decode()
        group.append(b)
    if group:
        decode()
