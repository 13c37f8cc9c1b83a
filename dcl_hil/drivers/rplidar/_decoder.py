"""The host stream decoder: response bytes in, `Descriptor` / `Response` / `Nodes` events out.

Every byte fed is decoded, still buffered, or counted in `Decoder.rejected` by reason.
"""

from __future__ import annotations

import itertools
import struct
from collections import Counter
from dataclasses import dataclass

import numpy as np

from dcl_hil.drivers.rplidar._constants import (
    DESCRIPTOR_LEN,
    NODE_LEN,
    SEND_MODE_MULTI,
    SEND_MODE_SINGLE,
)
from dcl_hil.drivers.rplidar._hunt import DescriptorHunt, capsule_segments, node_runs
from dcl_hil.drivers.rplidar._nodes import Nodes, decode_run
from dcl_hil.drivers.rplidar._records import NODE_DTYPE, capsule_starts, decode_nodes
from dcl_hil.drivers.rplidar._responses import PROBLEM_SKIP, PROBLEMS, stream_kind, typed_value
from dcl_hil.drivers.rplidar._values import Descriptor, Response

Event = Descriptor | Response | Nodes
_SLICE = 32768  # bytes decoded per step of a long feed: bounds the buffer
_RAMP = np.arange(1, 1 << 16, dtype=np.float64)
_SMALL_BATCH = 4  # at most this many capsules per batch: decoded lazily (see `Nodes`)


@dataclass(slots=True)
class _Stream:
    answer_type: int
    record_len: int
    kind: str  # "nodes" or "capsules"
    prev: np.ndarray | None = None  # last capsule (1, size), waiting for its successor
    prev_t: float = 0.0
    before_t: float | None = None  # arrival of the capsule before `prev`, if contiguous
    resync: bool = False


class Decoder:
    """Host-side response decoder: `feed(data, t)` returns the events completed by `data`.

    `t` is the arrival time of the last byte of `data`; earlier bytes are dated back at
    `byte_time` seconds per byte (10 bits at the line rate), never before the previous feed.
    Call `reset()` when a new request is sent (as the SDK's `exitLoopMode` does): what is
    buffered is counted as "discarded" and the decoder hunts for a descriptor again.

    Rejection reasons: descriptor_hunt, descriptor_mode (reserved send mode), zero_length
    (descriptor of length 0), oversize (single response too long), descriptor_type (a single
    response no request asks for), descriptor_stream (a scan stream no A2 mode sends),
    descriptor_length (a single response of a length its type never has), node_check (S/!S, C
    or angle), capsule_sync (sync nibbles), capsule_checksum, discarded. On a capsule checksum
    failure only the first byte is dropped and the hunt restarts at the next byte (the SDK drops
    the whole capsule, which can skip past a good capsule start after a lost byte).
    """

    def __init__(self, byte_time: float = 10 / 115200) -> None:
        self.byte_time = byte_time
        self.rejected: Counter[str] = Counter()
        self.bytes_fed = 0
        self.bytes_decoded = 0
        self.capsules_unpaired = 0  # validated capsules whose successor never came (no nodes)
        self._buf = bytearray()
        self._stream: _Stream | None = None
        self._restart = False
        self._rejected_since = 0
        self._chain = 0  # capsule chain: changes wherever pairing breaks
        self._seq = 0  # capsule batches emitted
        self._t_prev = float("-inf")
        self._timing = (0.0, 0, 0.0)  # (t, buffer end, t_first) of the current feed
        self._spread = float("-inf")  # end of the last capsule's sample times
        self.peak_buffered = 0  # the most bytes the buffer held at once

    @property
    def buffered(self) -> int:
        return len(self._buf)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    @property
    def streaming(self) -> int | None:
        """The answer type of the scan stream being decoded, or None."""
        return None if self._stream is None else self._stream.answer_type

    def reset(self) -> None:
        self._reject("discarded", len(self._buf))
        self._buf.clear()
        self._stream = None
        self._restart = False

    def _reject(self, reason: str, n: int) -> None:
        if n:
            self.rejected[reason] += n
            self._rejected_since += n

    def feed(self, data: bytes, t: float) -> list[Event]:
        """Events completed by `data`, whose last byte arrived at `t`.

        Long inputs are worked through in slices of `_SLICE` bytes, so the buffer never holds
        more than a slice and one partial response (`peak_buffered` ≤ 64 KiB).
        """
        self.bytes_fed += len(data)
        t_first = max(t - (len(data) - 1) * self.byte_time, self._t_prev)
        self._t_prev = max(t, self._t_prev)
        events: list[Event] = []
        view = memoryview(data)
        for a in range(0, max(len(data), 1), _SLICE):
            piece = view[a : a + _SLICE]
            self._buf += piece
            self.peak_buffered = max(self.peak_buffered, len(self._buf))
            # offsets count from the buffer start; `end` is where the whole of `data` ends
            self._timing = (t, len(self._buf) + len(data) - a - len(piece), t_first)
            pos = self._decode(events)
            del self._buf[:pos]
        return events

    def _decode(self, events: list[Event]) -> int:
        """Decode the buffer from its start; return how many bytes were used up."""
        pos, buf, hunt = 0, self._buf, None
        while pos < len(buf):
            if self._stream is not None:
                return self._decode_stream(pos, events)
            if hunt is None:  # classified once per slice: linear however many descriptors
                hunt = DescriptorHunt(np.frombuffer(bytes(buf), np.uint8), pos)
            rejected, pos, code = hunt.advance(pos)
            for reason, n in rejected.items():
                self._reject(reason, n)
            if code is None:
                break
            if code:
                self._reject(PROBLEMS[code], PROBLEM_SKIP[code])
                pos += PROBLEM_SKIP[code]
                continue
            word, dtype = struct.unpack_from("<IB", buf, pos + 2)
            length, mode = word & 0x3FFFFFFF, word >> 30
            if mode == SEND_MODE_SINGLE and len(buf) - pos < DESCRIPTOR_LEN + length:
                break
            d_end = pos + DESCRIPTOR_LEN
            events.append(Descriptor(length, mode, dtype, self._when(d_end)))
            self.bytes_decoded += DESCRIPTOR_LEN
            if mode == SEND_MODE_MULTI:
                self._stream = _Stream(dtype, length, stream_kind(dtype))
                self._chain += 1
                pos = d_end
                continue
            payload = bytes(buf[d_end : d_end + length])
            pos = d_end + length
            self.bytes_decoded += length
            value = typed_value(dtype, payload)
            events.append(Response(dtype, payload, self._when(pos), value))
        return pos

    def _when(self, pos_end: int) -> float:
        """Arrival time of the record ending at buffer offset `pos_end` (exclusive)."""
        t, end, t_first = self._timing
        return max(t - (end - pos_end) * self.byte_time, t_first)

    # -- multiple-response streams ----------------------------------------------------------
    def _decode_stream(self, pos: int, events: list[Event]) -> int:
        st = self._stream
        assert st is not None
        raw = bytes(self._buf)
        arr = np.frombuffer(raw, np.uint8)
        if st.kind == "capsules":
            return self._decode_capsule_stream(raw, arr, pos, events)
        return self._decode_nodes_stream(arr, pos, events)

    def _emit(
        self, events: list[Event], cols: tuple[np.ndarray, ...], t: np.ndarray, records: np.ndarray
    ) -> None:
        st = self._stream
        assert st is not None
        events.append(
            Nodes(
                st.answer_type,
                *cols,
                t=t,
                restart=self._restart,
                rejected_bytes=self._rejected_since,
                records=records,
            )
        )
        self._restart = False
        self._rejected_since = 0

    def _decode_nodes_stream(self, arr: np.ndarray, pos: int, events: list[Event]) -> int:
        st = self._stream
        assert st is not None
        count = (len(arr) - pos) // NODE_LEN
        if not st.resync and count:  # in sync, the usual case: decode, and see all checked
            records = arr[pos : pos + count * NODE_LEN].view(NODE_DTYPE)
            cols = decode_nodes(records)  # invalid records decode to sync 255 or angle -1
            if cols[0].max() < 2 and cols[2].min() >= 0:
                times = self._record_times([(pos, count)], None)
                self.bytes_decoded += count * NODE_LEN
                self._emit(events, cols, times, records)
                return pos + count * NODE_LEN
        runs, rejected, pos, st.resync = node_runs(arr, pos, st.resync)
        self._reject("node_check", rejected)
        if not runs:
            return pos
        if len(runs) == 1:
            (start, count), at = runs[0], None
            records = arr[start : start + count * NODE_LEN].view(NODE_DTYPE)
        else:
            starts = np.array([r[0] for r in runs])
            counts = np.array([r[1] for r in runs])
            first = np.repeat(np.cumsum(counts) - counts, counts)
            at = np.repeat(starts, counts) + NODE_LEN * (np.arange(len(first)) - first)
            rows = arr[at[:, None] + np.arange(NODE_LEN)]
            records = np.ascontiguousarray(rows).view(NODE_DTYPE).ravel()
        times = self._record_times(runs, at)
        self.bytes_decoded += len(times) * NODE_LEN
        self._emit(events, decode_nodes(records), times, records)
        return pos

    def _record_times(self, runs: list[tuple[int, int]], at: np.ndarray | None) -> np.ndarray:
        """Arrival times of the nodes of `runs` (each (start offset, count), back to back)."""
        t, end, t_first = self._timing
        per = NODE_LEN * self.byte_time
        if at is None:
            ((pos, count),) = runs
            ramp = _RAMP[:count] if count <= len(_RAMP) else np.arange(1.0, count + 1)
            times = (t - (end - pos) * self.byte_time) + per * ramp
        else:
            counts = np.array([r[1] for r in runs])
            bases = t - (end - np.array([r[0] for r in runs])) * self.byte_time
            first = np.repeat(np.cumsum(counts) - counts, counts)
            ramp = (np.arange(len(first)) - first + 1).astype(np.float64)
            times = np.repeat(bases, counts) + per * ramp
        return np.maximum(times, t_first, out=times)

    def _decode_capsule_stream(
        self, raw: bytes, arr: np.ndarray, pos: int, events: list[Event]
    ) -> int:
        """Validate every complete capsule (resynchronizing on bad ones), then pair them.

        Times and S flags are read per capsule in Python from `raw` (the bytes of `arr`): a
        poll loop's feed holds a capsule or two, where each numpy call would cost more.
        """
        st = self._stream
        assert st is not None
        size = st.record_len
        segments, rejected, pos = capsule_segments(raw, arr, pos, size)
        for reason, n in rejected.items():
            self._reject(reason, n)
        # valid blocks (capsules, arrival times, S = 1 rows); None = a gap
        items: list[tuple[np.ndarray, list[float], list[int]] | None] = []
        for seg in segments:
            if seg is None:
                items.append(None)
                continue
            a, b = seg
            times = [self._when(q) for q in range(a + size, b + 1, size)]
            flagged = [i for i, b3 in enumerate(raw[a + 3 : b : size]) if b3 & 0x80]
            items.append((arr[a:b].reshape(-1, size), times, flagged))
            self.bytes_decoded += b - a
        if items:
            self._pair(items, events)
        return pos

    def _pair(self, items: list, events: list[Event]) -> None:
        """Decode runs of consecutive capsules; a gap or an S = 1 capsule breaks the pairing."""
        st = self._stream
        assert st is not None
        run: list[np.ndarray] = [] if st.prev is None else [st.prev]  # (k, size) blocks
        run_t: list[float] = [] if st.prev is None else [st.prev_t]  # one arrival per capsule
        before = st.before_t if st.prev is not None else None

        def flush() -> None:
            # Samples of capsule i were measured while capsule i-1 was on its way: spread them
            # over [arrival(i-1), arrival(i)), which keeps point times monotonic.
            nonlocal before
            if not run:
                return
            caps = run[0] if len(run) == 1 else np.concatenate(run)
            if len(run_t) >= 2:
                # a chain's first capsule has no predecessor: assume the next one's spacing,
                # but never reach back before the samples already spread (a gap may follow)
                first = max(2 * run_t[0] - run_t[1], self._spread) if before is None else before
                self._emit_capsules(events, caps, [first, *run_t[:-2]], run_t[:-1])
                before = self._spread = run_t[-2]
            run[:] = [caps[-1:]]
            del run_t[:-1]

        def drop() -> None:
            nonlocal before
            flush()
            self.capsules_unpaired += len(run_t)
            run.clear()
            run_t.clear()
            before = None
            self._chain += 1

        for item in items:
            if item is None:
                drop()
                continue
            block, tb, starts = item
            if not starts:
                run.append(block)
                run_t.extend(tb)
                continue
            for a, b in itertools.pairwise([0, *starts, len(block)]):
                if a == b:
                    continue
                if block[a, 3] & 0x80:  # S = 1: restart decoding from this capsule (§5.1)
                    drop()
                    self._restart = True
                run.append(block[a:b])
                run_t.extend(tb[a:b])
        flush()
        st.prev, st.prev_t = (run[0], run_t[0]) if run else (None, 0.0)
        st.before_t = before

    def _emit_capsules(
        self, events: list[Event], caps: np.ndarray, edges: list[float], ends: list[float]
    ) -> None:
        """Nodes of caps[:-1]: lazily decoded for a few capsules, at once for a big block."""
        st = self._stream
        assert st is not None
        self._seq += 1
        if len(caps) - 1 > _SMALL_BATCH:
            cols, times = decode_run(caps, np.array(edges), np.array(ends))
            self._emit(events, cols, times, caps[:-1])
            return
        events.append(
            Nodes._lazy(
                st.answer_type,
                caps,
                edges,
                ends,
                capsule_starts(caps),
                (self._chain, self._seq),
                self._restart,
                self._rejected_since,
            )
        )
        self._restart = False
        self._rejected_since = 0
