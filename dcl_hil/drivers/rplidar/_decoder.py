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
    MAX_SINGLE_RESPONSE,
    NODE_LEN,
    SEND_MODE_MULTI,
    SEND_MODE_SINGLE,
    SYNC,
)
from dcl_hil.drivers.rplidar._nodes import Nodes, decode_run
from dcl_hil.drivers.rplidar._records import (
    NODE_DTYPE,
    capsule_starts,
    capsules_ok,
    decode_nodes,
    node_ok,
)
from dcl_hil.drivers.rplidar._responses import stream_kind, typed_value
from dcl_hil.drivers.rplidar._values import Descriptor, RawRecords, Response

Event = Descriptor | Response | Nodes | RawRecords
_RAMP = np.arange(1, 1 << 16, dtype=np.float64)
_SMALL_BATCH = 4  # at most this many capsules per batch: decoded lazily (see `Nodes`)


@dataclass(slots=True)
class _Stream:
    answer_type: int
    record_len: int
    kind: str = "raw"  # "nodes", "capsules" or "raw" (undecoded records)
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
    (descriptor of length 0), oversize (single response too long), node_check (S/!S, C or angle),
    capsule_sync (sync nibbles), capsule_checksum, discarded. On a capsule checksum failure only
    the first byte is dropped and the hunt restarts at the next byte (the SDK drops the whole
    capsule, which can skip past a good capsule start after a lost byte).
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
        self.bytes_fed += len(data)
        end = len(self._buf) + len(data)
        self._buf += data
        t_first = max(t - (len(data) - 1) * self.byte_time, self._t_prev)
        self._t_prev = t
        self._timing = (t, end, t_first)
        when = self._when
        events: list[Event] = []
        pos = 0
        buf = self._buf
        while pos < len(buf):
            if self._stream is not None:
                pos = self._decode_stream(pos, when, events)
                break
            j = buf.find(b"\xa5\x5a", pos)
            if j < 0:
                keep = 1 if buf[-1] == SYNC else 0
                self._reject("descriptor_hunt", len(buf) - pos - keep)
                pos = len(buf) - keep
                break
            self._reject("descriptor_hunt", j - pos)
            pos = j
            if len(buf) - pos < DESCRIPTOR_LEN:
                break
            word, dtype = struct.unpack_from("<IB", buf, pos + 2)
            length, mode = word & 0x3FFFFFFF, word >> 30
            if mode > SEND_MODE_MULTI:
                self._reject("descriptor_mode", 1)
                pos += 1
                continue
            if length == 0:
                self._reject("zero_length", DESCRIPTOR_LEN)
                pos += DESCRIPTOR_LEN
                continue
            if mode == SEND_MODE_SINGLE and length > MAX_SINGLE_RESPONSE:
                self._reject("oversize", 1)
                pos += 1
                continue
            if mode == SEND_MODE_SINGLE and len(buf) - pos < DESCRIPTOR_LEN + length:
                break
            d_end = pos + DESCRIPTOR_LEN
            events.append(Descriptor(length, mode, dtype, float(when(d_end))))
            self.bytes_decoded += DESCRIPTOR_LEN
            if mode == SEND_MODE_MULTI:
                self._stream = _Stream(dtype, length, stream_kind(dtype, length))
                self._chain += 1
                pos = d_end
                continue
            payload = bytes(buf[d_end : d_end + length])
            pos = d_end + length
            self.bytes_decoded += length
            events.append(Response(dtype, payload, float(when(pos)), typed_value(dtype, payload)))
        del buf[:pos]
        return events

    def _when(self, pos_end):
        """Arrival time of the record ending at buffer offset(s) `pos_end` (exclusive)."""
        t, end, t_first = self._timing
        return np.maximum(t - (end - np.asarray(pos_end)) * self.byte_time, t_first)

    # -- multiple-response streams ----------------------------------------------------------
    def _decode_stream(self, pos: int, when, events: list[Event]) -> int:
        st = self._stream
        assert st is not None
        if st.kind == "capsules":
            return self._decode_capsule_stream(pos, when, events)
        arr = np.frombuffer(bytes(self._buf), np.uint8)
        if st.kind == "nodes":
            return self._decode_nodes_stream(arr, pos, events)
        n = (len(arr) - pos) // st.record_len * st.record_len
        if n:
            events.append(
                RawRecords(st.answer_type, arr[pos : pos + n].tobytes(), float(when(pos + n)))
            )
            self.bytes_decoded += n
        return pos + n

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
        ok: np.ndarray | None = None  # every-position check, only needed to resync
        chunks: list[tuple[np.ndarray, ...]] = []
        ends: list[np.ndarray] = []  # per-record arrival times
        recs: list[np.ndarray] = []
        while pos + NODE_LEN <= len(arr):
            if st.resync:
                ok = node_ok(arr) if ok is None else ok
                found = self._node_resync(ok, pos, len(arr))
                self._reject("node_check", found[0] - pos)
                pos = found[0]
                if not found[1]:
                    break
                st.resync = False
            n = (len(arr) - pos) // NODE_LEN
            rec = arr[pos : pos + n * NODE_LEN].view(NODE_DTYPE)
            cols = decode_nodes(rec)
            if cols[0].max() < 2 and cols[2].min() >= 0:
                good = n
            else:
                good = int(np.argmin((cols[0] < 2) & (cols[2] >= 0)))
            if good:
                chunks.append(tuple(c[:good] for c in cols) if good < n else cols)
                recs.append(rec[:good])
                ends.append(self._record_times(pos, good))
                pos += good * NODE_LEN
            if good < n:
                self._reject("node_check", 1)
                pos += 1
                st.resync = True
        if chunks:
            if len(chunks) == 1:
                cols, times, records = chunks[0], ends[0], recs[0]
            else:
                cols = tuple(np.concatenate(c) for c in zip(*chunks, strict=True))
                times, records = np.concatenate(ends), np.concatenate(recs)
            self.bytes_decoded += len(times) * NODE_LEN
            self._emit(events, cols, times, records)
        return pos

    def _record_times(self, pos: int, count: int) -> np.ndarray:
        """Arrival times of `count` back-to-back nodes starting at buffer offset `pos`."""
        t, end, t_first = self._timing
        per = NODE_LEN * self.byte_time
        base = t - (end - pos) * self.byte_time
        ramp = _RAMP[:count] if count <= len(_RAMP) else np.arange(1.0, count + 1)
        times = base + per * ramp
        if base + per < t_first:
            np.maximum(times, t_first, out=times)
        return times

    @staticmethod
    def _node_resync(ok: np.ndarray, pos: int, n: int) -> tuple[int, bool]:
        """(position, accepted): the first position whose record and next two records check.

        Not accepted means more data is needed; bytes before the position are rejected.
        """
        for p in np.flatnonzero(ok[pos:]) + pos:
            p = int(p)
            if p + 3 * NODE_LEN > n:
                return p, False
            if ok[p + NODE_LEN] and ok[p + 2 * NODE_LEN]:
                return p, True
        return max(pos, n - NODE_LEN + 1), False

    def _decode_capsule_stream(self, pos: int, when, events: list[Event]) -> int:
        """Validate every complete capsule (resynchronizing on bad ones), then pair them."""
        st = self._stream
        assert st is not None
        size = st.record_len
        buf = self._buf
        # valid blocks (capsules, arrival times, S = 1 rows); None = a gap
        items: list[tuple[np.ndarray, list[float], list[int]] | None] = []
        while pos + size <= len(buf):
            n = (len(buf) - pos) // size
            block = np.frombuffer(bytes(buf[pos : pos + n * size]), np.uint8).reshape(n, size)
            sync_ok, sum_ok = capsules_ok(block)
            bad = np.flatnonzero(~(sync_ok & sum_ok))
            good = n if len(bad) == 0 else int(bad[0])
            if good:
                block = block[:good]
                times = when(pos + size * np.arange(1, good + 1)).tolist()
                items.append((block, times, np.flatnonzero(block[:, 3] & 0x80).tolist()))
            self.bytes_decoded += good * size
            pos += good * size
            if good < n:
                self._reject("capsule_checksum" if sync_ok[good] else "capsule_sync", 1)
                pos += 1
                rest = np.frombuffer(bytes(buf[pos:]), np.uint8)
                hit = np.flatnonzero(((rest[:-1] >> 4) == 0xA) & ((rest[1:] >> 4) == 0x5))
                skip = int(hit[0]) if len(hit) else max(0, len(rest) - 1)
                self._reject("capsule_sync", skip)
                pos += skip
                items.append(None)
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
                first = 2 * run_t[0] - run_t[1] if before is None else before
                self._emit_capsules(events, caps, [first, *run_t[:-2]], run_t[:-1])
                before = run_t[-2]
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
