"""Where the valid records of a stream buffer are: runs, gaps and rejected bytes, in linear time.

The stream decoder resynchronizes byte-wise, so one bad record must not cost a pass over the rest
of the buffer: each function here checks every candidate position of the buffer at once with
numpy, then walks from run to run in Python (one step per run or gap, never per byte).
"""

from __future__ import annotations

import numpy as np

from dcl_hil.drivers.rplidar._checksum import prefix_xor
from dcl_hil.drivers.rplidar._constants import DESCRIPTOR_LEN, NODE_LEN, SYNC, SYNC2
from dcl_hil.drivers.rplidar._records import capsule_ok, node_ok
from dcl_hil.drivers.rplidar._responses import PROBLEMS, descriptor_problems

Segment = tuple[int, int] | None  # (start, stop) of back-to-back valid records, or a gap


class DescriptorHunt:
    """Every `A5 5A` of a buffer classified at once (`descriptor_problems`), then walked.

    A descriptor no A2 can send loses one byte (zero length: all seven) under its reason, the
    bytes between candidates are "descriptor_hunt"; `advance` stops at the next descriptor to
    act on: one an A2 can send, a zero-length one, or one not complete yet.
    """

    def __init__(self, arr: np.ndarray, pos: int) -> None:
        self.arr = arr
        n = len(arr)
        self.hits = np.flatnonzero((arr[pos:-1] == SYNC) & (arr[pos + 1 :] == SYNC2)) + pos
        complete = self.hits[self.hits <= n - DESCRIPTOR_LEN]
        rows = arr[complete[:, None] + np.arange(DESCRIPTOR_LEN)]
        self.codes = descriptor_problems(rows.reshape(-1, DESCRIPTOR_LEN))
        waits = np.ones(len(self.hits) - len(complete), bool)  # incomplete: wait for more
        acts = (self.codes == 0) | (self.codes == 2)  # accepted or zero length
        self.stop_idx = np.flatnonzero(np.concatenate([acts, waits]))
        self.stops = self.hits[self.stop_idx]

    def advance(self, p: int) -> tuple[dict[str, int], int, int | None]:
        """(bytes rejected by reason, where the walk from `p` stops, the problem code of the
        descriptor there: 0 accepted, 2 zero length, None when incomplete or none is left)."""
        n, hits = len(self.arr), self.hits
        j = int(np.searchsorted(hits, p))
        k = int(np.searchsorted(self.stops, p))
        if k < len(self.stops):
            stop, i = int(self.stops[k]), int(self.stop_idx[k])
            code = int(self.codes[i]) if i < len(self.codes) else None
        else:
            stop, i, code = n - (1 if self.arr[-1] == SYNC else 0), len(hits), None
        skipped = np.bincount(self.codes[j:i], minlength=len(PROBLEMS))
        rejected = {PROBLEMS[c]: int(m) for c, m in enumerate(skipped) if m}
        hunted = stop - p - int(skipped.sum())
        if hunted:
            rejected["descriptor_hunt"] = hunted
        return rejected, stop, code


def capsule_segments(
    raw: bytes, arr: np.ndarray, pos: int, size: int
) -> tuple[list[Segment], dict[str, int], int]:
    """(segments, rejected bytes by reason, where decoding stops) for capsules from `pos` of
    `raw` (`arr` is the same bytes as an array).

    A bad capsule loses its first byte ("capsule_sync" or "capsule_checksum" by what failed);
    the hunt then skips to the next sync-nibble pair, each failed candidate losing one byte as
    "capsule_checksum", the bytes between them "capsule_sync". Decoding stops at a candidate
    that is not complete yet, or one byte before the end if none is left. In sync this walks
    from capsule to capsule; at the first bad one, every candidate from `pos` is checked at
    once, then the walk goes from run to run.
    """
    n = len(raw)
    if pos + size > n:
        return [], {}, pos
    prefix = prefix_xor(arr)
    prefix_bytes = prefix.tobytes()
    valid_at: set[int] | None = None  # every valid capsule start, once hunting
    segments: list[Segment] = []
    rejected = {"capsule_sync": 0, "capsule_checksum": 0}
    p = pos
    while p + size <= n:
        q = p
        if valid_at is None:
            while q + size <= n and capsule_ok(raw, prefix_bytes, q, size):
                q += size
        else:
            while q in valid_at:
                q += size
        if q > p:
            segments.append((p, q))
            p = q
            continue
        sync_ok = raw[p] >> 4 == 0xA and raw[p + 1] >> 4 == 0x5
        rejected["capsule_checksum" if sync_ok else "capsule_sync"] += 1
        if valid_at is None:
            hi = arr[pos:] >> 4
            cand = np.flatnonzero((hi[:-1] == 0xA) & (hi[1:] == 0x5)) + pos
            complete = cand[cand <= n - size]
            is_valid = capsule_ok(arr, prefix, complete, size)
            waits = np.ones(len(cand) - len(complete), bool)  # incomplete: wait for more
            stop_idx = np.flatnonzero(np.concatenate([is_valid, waits]))
            stops = cand[stop_idx]
            valid_at = set(complete[is_valid].tolist())
        j = int(np.searchsorted(cand, p, "right"))
        k = int(np.searchsorted(stops, p, "right"))
        target, failed = (
            (int(stops[k]), int(stop_idx[k]) - j) if k < len(stops) else (n - 1, len(cand) - j)
        )
        rejected["capsule_checksum"] += failed
        rejected["capsule_sync"] += target - p - 1 - failed
        segments.append(None)
        p = target
    return segments, {k: v for k, v in rejected.items() if v}, p


def node_runs(
    arr: np.ndarray, pos: int, resync: bool
) -> tuple[list[tuple[int, int]], int, int, bool]:
    """(runs of (start, count) valid nodes, bytes rejected, where decoding stops, resyncing).

    In sync, a run continues while records check (S != !S, C = 1, angle < 360°); a bad record
    loses one byte and starts a resync, which accepts the first position whose record and next
    two records check (bytes before it are rejected) and waits for data to decide closer to
    the end.
    """
    n = len(arr)
    ok = node_ok(arr, np.arange(max(n - NODE_LEN + 1, 0)))  # ok[p]: the record at p checks
    if len(ok) == 0:
        return [], 0, pos, resync
    rows = -(-len(ok) // NODE_LEN) + 1
    grid = np.zeros(rows * NODE_LEN, bool)
    grid[: len(ok)] = ok
    # first failing record at or after each position, stepping a record at a time
    fail_row = np.where(grid.reshape(rows, NODE_LEN), rows, np.arange(rows)[:, None])
    fail_row = np.minimum.accumulate(fail_row[::-1], axis=0)[::-1]
    run_stop = (fail_row * NODE_LEN + np.arange(NODE_LEN)).ravel()
    # resync candidates: the record and the next two check, or too close to the end to tell
    triple = ok.copy()
    if len(ok) > 2 * NODE_LEN:
        triple[: len(ok) - 2 * NODE_LEN] &= ok[NODE_LEN:-NODE_LEN] & ok[2 * NODE_LEN :]
    resync_at = np.flatnonzero(triple)
    runs: list[tuple[int, int]] = []
    rejected = 0
    while pos + NODE_LEN <= n:
        if resync:
            k = int(np.searchsorted(resync_at, pos))
            found = int(resync_at[k]) if k < len(resync_at) else max(pos, n - NODE_LEN + 1)
            rejected += found - pos
            pos = found
            if k == len(resync_at) or pos + 3 * NODE_LEN > n:
                break
            resync = False
        count = (int(run_stop[pos]) - pos) // NODE_LEN
        if count:
            runs.append((pos, count))
            pos += count * NODE_LEN
        if pos + NODE_LEN <= n:
            rejected += 1
            pos += 1
            resync = True
    return runs, rejected, pos, resync
