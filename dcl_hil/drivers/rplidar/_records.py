"""Measurement records, both roles: vectorized codecs of nodes (§4), legacy capsules (§5.2) and
ultra capsules (§5.3, §5.6), and the checks a stream decoder runs on them.

Everything works on whole arrays of records; `decode_express` is the one-pair convenience form.
"""

from __future__ import annotations

import numpy as np

from dcl_hil.drivers.rplidar._constants import (
    CAPSULE_LEN,
    NODE_LEN,
    Q6_FULL,
    Q16_FULL,
    ULTRA_CAPSULE_LEN,
)
from dcl_hil.drivers.rplidar._models import (
    OFF_TABLE,
    OFF_TABLE32,
    Q14_OF_Q6,
    VBS_DIST,
    VBS_LEVEL,
    vbs_decode,
    vbs_encode,
)
from dcl_hil.drivers.rplidar._values import HQNode
from dcl_hil.drivers.rplidar.errors import LocalProtocolError


# --- device role (§4, §5.6) -----------------------------------------------------------------
def encode_nodes(
    start: np.ndarray, quality: np.ndarray, angle_q6: np.ndarray, dist_q2: np.ndarray
) -> bytes:
    """Standard 5-byte nodes (§4) for arrays of S flags, quality 0..63, angle Q6, distance Q2."""
    s = np.asarray(start, np.int64) & 1
    q = np.asarray(quality, np.int64) & 0x3F
    a = np.asarray(angle_q6, np.int64) % Q6_FULL
    d = np.asarray(dist_q2, np.int64) & 0xFFFF
    out = np.empty((len(s), NODE_LEN), np.uint8)
    out[:, 0] = s | ((1 - s) << 1) | (q << 2)
    out[:, 1] = ((a & 0x7F) << 1) | 1
    out[:, 2] = a >> 7
    out[:, 3] = d & 0xFF
    out[:, 4] = d >> 8
    return out.tobytes()


def _with_headers(payload: np.ndarray, start_q6: np.ndarray, start_flag: np.ndarray) -> bytes:
    """Capsules from their (M, L) payloads (or one (L,) payload; L a multiple of 4): sync
    nibbles + checksum, start angle and S flag.

    The checksum is the XOR of bytes 2.. of the capsule: of the payload and of the angle word.
    XOR is associative, so a payload's XOR is that of its 32-bit words, folded to one byte. A
    capsule or two per call (the mock's usual), so the headers are built in Python.
    """
    raw, n = payload.tobytes(), payload.shape[-1]
    m = len(raw) // n
    words = np.frombuffer(raw, np.uint32).reshape(m, n // 4)
    sums = np.bitwise_xor.reduce(words, axis=1).tolist()
    out = []
    for i, (angle, s) in enumerate(zip(start_q6, start_flag, strict=True)):
        w = (int(angle) % Q6_FULL) | (int(s) << 15)  # int(): as astype(int64), truncating
        lo, hi = w & 0xFF, (w >> 8) & 0xFF
        x = sums[i]
        x ^= x >> 16
        c = (x ^ (x >> 8) ^ lo ^ hi) & 0xFF
        out.append(bytes((0xA0 | (c & 0xF), 0x50 | (c >> 4), lo, hi)))
        out.append(raw[i * n : (i + 1) * n])
    return b"".join(out)


def encode_capsules(
    start_q6: np.ndarray, start_flag: np.ndarray, dist_mm: np.ndarray, dtheta_q3: np.ndarray
) -> bytes:
    """Legacy express capsules (§5.2): M start angles, S flags, (M, 32) distances and dθ."""
    d = np.asarray(dist_mm, np.int64) & 0x3FFF
    dq = np.asarray(dtheta_q3, np.int64) & 0x3F
    m = d.shape[0]
    cab = np.zeros((m, 16, 5), np.uint8)
    w1 = (d[:, 0::2] << 2) | (dq[:, 0::2] >> 4)
    w2 = (d[:, 1::2] << 2) | (dq[:, 1::2] >> 4)
    cab[:, :, 0], cab[:, :, 1] = w1 & 0xFF, w1 >> 8
    cab[:, :, 2], cab[:, :, 3] = w2 & 0xFF, w2 >> 8
    cab[:, :, 4] = (dq[:, 0::2] & 0xF) | ((dq[:, 1::2] & 0xF) << 4)
    return _with_headers(cab.reshape(m, 80), start_q6, start_flag)


def _prediction_fields(delta: np.ndarray, level: int) -> np.ndarray:
    """10-bit field of samples 1/2 at `delta` = distance − base mm: round(delta / 2**level),
    or 0x1FF when that falls outside −511..510 (§5.6)."""
    p = np.rint(delta / (1 << level)).astype(np.int64)
    return np.where((p >= -511) & (p <= 510), p & 0x3FF, 0x1FF)


# Ultra-capsule tables, indexed by distance mm clipped to [0, _ULTRA_CAP] (every distance from
# 28656 mm on has major 4095; every sample from _ULTRA_CAP on predicts out of range from any
# major, as a clipped one does): the major, and _ULTRA_KEY = where the major's level block
# starts in the field tables, minus its base. A field table holds the 10-bit prediction field of
# every level and every delta = sample − base in [-_ULTRA_HALF, _ULTRA_HALF), pre-shifted to its
# place in the word; a sample of 0 (no return) reads as _ULTRA_NO_RETURN, whose deltas are
# invalid at every level. So a prediction is one add and one lookup.
_ULTRA_CAP = 40960  # > 28656 + 8184 (511.5 · 16: the widest valid delta)
_ULTRA_HALF = 45056  # > 16384 + 28656: the most negative delta (a no-return sample)
_ULTRA_NO_RETURN = -16384
_ULTRA_MAJOR = vbs_encode(np.arange(_ULTRA_CAP + 1)).astype("<u4")  # (words are LE on the wire)
_base, _level = vbs_decode(_ULTRA_MAJOR)
_ULTRA_KEY = _ULTRA_HALF + _level * (2 * _ULTRA_HALF) - _base
_ULTRA_SAMPLE = np.arange(_ULTRA_CAP + 1)
_ULTRA_SAMPLE[0] = _ULTRA_NO_RETURN
_fields = np.concatenate(
    [_prediction_fields(np.arange(-_ULTRA_HALF, _ULTRA_HALF), lvl) for lvl in range(5)]
).astype("<u4")
_ULTRA_FIELD_1, _ULTRA_FIELD_2 = _fields << 12, _fields << 22
del _base, _level, _fields
_ZERO, _CAP = np.int64(0), np.int64(_ULTRA_CAP)  # numpy scalars: cheaper ufunc calls


def encode_ultra_capsules(
    start_q6: np.ndarray, start_flag: np.ndarray, dist_mm: np.ndarray, next_major_mm: np.ndarray
) -> bytes:
    """Ultra capsules (§5.6): (M, 96) distances; `next_major_mm[i]` is sample 0 of capsule i+1."""
    d = np.asarray(dist_mm, np.int64)
    rows = np.empty((d.shape[0], 97), np.int64)
    rows[:, :96] = d
    rows[:, 96] = next_major_mm
    return encode_ultra_rows(start_q6, start_flag, rows)


def encode_ultra_rows(
    start_q6: np.ndarray, start_flag: np.ndarray, rows: np.ndarray, *, in_range: bool = False
) -> bytes:
    """Ultra capsules from (M, 97) rows: a capsule's 96 distances [mm], then the next one's first
    (or from one (97,) row, the mock's usual: 1-D views and lookups cost less).

    Each 32-bit word holds a major (sample 0 of a triple, VBS) and the predictions of samples 1
    and 2 from it (sample 1 from the next major when this one is 0), 0x1FF when a prediction is
    invalid or its sample is 0. A negative distance encodes as 0 (no return). `in_range`: the
    caller guarantees 0 <= rows <= 40960 (a lidar's own range), so they need no clipping.
    """
    if in_range:
        d = rows
    else:
        d = np.maximum(rows, _ZERO)  # (np.clip costs 3 times more on small arrays)
        np.minimum(d, _CAP, out=d)
    s = _ULTRA_SAMPLE[d]
    major = d[..., 0::3]  # (M, 33): the 32 majors, then the next capsule's first
    m0 = major[..., :-1]
    ref1 = np.where(m0 == 0, major[..., 1:], m0)
    words = _ULTRA_MAJOR[m0]
    words |= _ULTRA_FIELD_1[s[..., 1:96:3] + _ULTRA_KEY[ref1]]
    words |= _ULTRA_FIELD_2[s[..., 2:96:3] + _ULTRA_KEY[major[..., 1:]]]
    return _with_headers(words.view(np.uint8), start_q6, start_flag)  # words: "<u4"


# --- host role (§4, §5.2, §5.3) -------------------------------------------------------------
# a standard node seen as fields: b0 = S, !S, quality; w = C | angle_q6 << 1; d = distance_q2
NODE_DTYPE = np.dtype([("b0", "u1"), ("w", "<u2"), ("d", "<u2")])
# per-field lookup tables (the hot path is a few table takes instead of bit arithmetic)
_B = np.arange(256)
_W = np.arange(1 << 16)
_B0_OK = ((_B ^ (_B >> 1)) & 1).astype(bool)  # S != !S
_W_OK = ((_W & 1) == 1) & ((_W >> 1) < Q6_FULL)  # C = 1 and angle < 360°
# sync flag, or 255 where S == !S; HQ angle, or -1 where C = 0 or angle >= 360°
_SYNC_OF_B0 = np.where(_B0_OK, _B & 1, 255).astype(np.uint8)
_Q_OF_B0 = (_B & 0xFC).astype(np.uint8)  # quality << 2, the SDK's HQ quality
_Q14_OF_W = np.where(_W_OK, Q14_OF_Q6[(_W >> 1) % Q6_FULL], -1).astype(np.int32)


def node_ok(arr: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Whether the standard node starting at each offset `at` of `arr` checks (S != !S, C = 1,
    angle < 360°)."""
    w = arr[at + 1].astype(np.uint16) | (arr[at + 2].astype(np.uint16) << 8)
    return _B0_OK[arr[at]] & _W_OK[w]


def decode_nodes(records: np.ndarray) -> tuple[np.ndarray, ...]:
    """Standard nodes (`NODE_DTYPE` array) -> HQ (sync_flag, quality, angle_z_q14, dist_mm_q2).

    Invalid records show as sync_flag 255 or angle_z_q14 -1 (the stream decoder checks them).
    """
    b0 = records["b0"]
    return (_SYNC_OF_B0[b0], _Q_OF_B0[b0], _Q14_OF_W[records["w"]], records["d"])


_K32 = np.arange(32, dtype=np.int32)
_K96 = np.arange(96, dtype=np.int32)
# HQ angle of a raw Q6 angle in [-360°, 1080°) after the SDK's single wrap (+360° if negative,
# -360° if >= 360°; only corrupt capsule spans get past 720°), indexed by angle_q6 + 23040
_A = np.arange(-Q6_FULL, 3 * Q6_FULL, dtype=np.int64)
_A = np.where(_A < 0, _A + Q6_FULL, np.where(_A >= Q6_FULL, _A - Q6_FULL, _A))
_Q14_WRAP = ((_A << 8) // 90).astype(np.int32)


def _pair_angles(caps: np.ndarray, n: int) -> np.ndarray:
    """Q16 raw angle of each sample of capsule pairs (i, i+1).

    int32 is enough: the 15-bit start angles (up to 512°) keep acc within ±2^27.
    """
    sq6 = caps[:, 2].astype(np.int32) | ((caps[:, 3] & 0x7F).astype(np.int32) << 8)
    a0 = sq6[:-1] << 2
    span = (sq6[1:] << 2) - a0
    span += (span < 0) * (360 << 8)
    step = ((span << 3) if n == 32 else (span << 3) // 3)[:, None]
    return (a0 << 8)[:, None] + (_K32 if n == 32 else _K96)[None, :] * step


def capsule_starts(caps: np.ndarray) -> list[int]:
    """Indices of the nodes of pairs (caps[i], caps[i+1]) that start a revolution.

    The SDK's test: node k of a pair starts one when (acc_k + step) mod 360° < step, with
    acc_k = a0 + k·step (`_pair_angles`); for step > 0 that is the first k with
    a0 + (k+1)·step >= j·360° for each multiple j passed, none for step <= 0. Worked out in
    Python integers from the start angles alone: no samples needed, so a poll's one or two
    capsules cost microseconds, and a revolution start is rare (the decoders build their sync
    flags from this list).
    """
    n = 32 if caps.shape[1] == CAPSULE_LEN else 96
    sq6 = [lo | (hi & 0x7F) << 8 for lo, hi in caps[:, 2:4].tolist()]
    out = []
    for i in range(len(sq6) - 1):
        a0 = sq6[i] << 2
        span = (sq6[i + 1] << 2) - a0
        if span < 0:
            span += 360 << 8
        step = (span << 3) if n == 32 else (span << 3) // 3
        if step <= 0:
            continue
        acc0 = a0 << 8
        for j in range((acc0 + step) // Q16_FULL, (acc0 + step * n) // Q16_FULL + 1):
            k = -((acc0 - j * Q16_FULL) // step) - 1  # ceil((j·F − acc0) / step) − 1
            if 0 <= k < n:
                out.append(i * n + k)
    return out


# the two sync bytes of a capsule whose bytes 2.. XOR to c (index): sync nibbles A/5 carrying
# c's low and high nibbles (§5.1)
_C = np.arange(256)
_SYNC_LO = (0xA0 | (_C & 0xF)).astype(np.uint8)
_SYNC_HI = (0x50 | (_C >> 4)).astype(np.uint8)


def capsule_ok(raw, prefix, at, size: int):
    """Whether the capsule of `size` bytes at offset `at` of `raw` checks: sync nibbles A/5, XOR
    of bytes 2.. equal to the split checksum nibbles (§5.1). `prefix` is `prefix_xor(raw)`.

    One expression for both uses: `raw`, `prefix` as bytes and `at` an int (a poll loop's
    feed: one capsule, a few integer operations), or as uint8 arrays and an offset array
    (a hunt: every candidate of a buffer at once, a handful of numpy calls).
    """
    c = prefix[at + size] ^ prefix[at + 2]
    return (raw[at] == _SYNC_LO[c]) & (raw[at + 1] == _SYNC_HI[c])


def _hq(caps: np.ndarray, angle_q6: np.ndarray, dist_q2: np.ndarray) -> tuple[np.ndarray, ...]:
    sync = np.full(angle_q6.shape, 2, np.uint8)  # 1 on a new revolution, else 2
    sync.flat[capsule_starts(caps)] = 1
    quality = (dist_q2 != 0) * np.uint8(188)
    return sync, quality, _Q14_WRAP[angle_q6 + Q6_FULL], dist_q2


def decode_capsule_pairs(caps: np.ndarray) -> tuple[np.ndarray, ...]:
    """(M+1, 84) consecutive legacy capsules -> HQ node arrays (M, 32) for capsules 0..M-1."""
    acc = _pair_angles(caps, 32)
    cab = caps[:-1, 4:].reshape(-1, 16, 5).astype(np.int64)
    w1 = cab[:, :, 0] | (cab[:, :, 1] << 8)
    w2 = cab[:, :, 2] | (cab[:, :, 3] << 8)
    m = cab.shape[0]
    dist = np.empty((m, 32), np.int64)
    dq3 = np.empty((m, 32), np.int64)
    dist[:, 0::2], dist[:, 1::2] = w1 & 0xFFFC, w2 & 0xFFFC
    dq3[:, 0::2] = (cab[:, :, 4] & 0xF) | ((w1 & 3) << 4)
    dq3[:, 1::2] = (cab[:, :, 4] >> 4) | ((w2 & 3) << 4)
    return _hq(caps, (acc - (dq3 << 13)) >> 10, dist)


# a 10-bit prediction code as a signed value, and whether it is one (not −512 / +511 = no return)
_P10 = (np.arange(1024, dtype=np.int64) ^ 0x200) - 0x200
_P10_OK = (_P10 != -512) & (_P10 != 511)


def decode_ultra_pairs(caps: np.ndarray) -> tuple[np.ndarray, ...]:
    """(M+1, 132) consecutive ultra capsules -> HQ node arrays (M, 96) for capsules 0..M-1."""
    acc = _pair_angles(caps, 96)
    m = len(caps) - 1
    words = np.ascontiguousarray(caps[:, 4:]).view("<u4").astype(np.int64)  # (M+1, 32)
    # every major of capsules 0..M-1 and the first of capsule M: major k's successor is k + 1
    majors = (words & 0xFFF).ravel()[: m * 32 + 1]
    dist, level = VBS_DIST[majors], VBS_LEVEL[majors]
    d0, d1 = dist[:-1].reshape(m, 32), dist[1:].reshape(m, 32)
    l0, l1 = level[:-1].reshape(m, 32), level[1:].reshape(m, 32)
    w = words[:-1]
    p1, p2 = (w >> 12) & 0x3FF, w >> 22
    # sample 1 predicts from its own major, or from the next one where its own is 0 (no return)
    own = d0 != 0
    base, lb = np.where(own, d0, d1), np.where(own, l0, l1)
    s1 = np.where(_P10_OK[p1], (((_P10[p1] << lb) + base) << 2) & 0xFFFFFFFF, 0)
    s2 = np.where(_P10_OK[p2], (((_P10[p2] << l1) + d1) << 2) & 0xFFFFFFFF, 0)
    out = np.empty((m, 96), np.int64)
    out[:, 0::3], out[:, 1::3], out[:, 2::3] = d0 << 2, s1, s2
    return _hq(caps, (acc - OFF_TABLE32[np.minimum(out, len(OFF_TABLE) - 1)]) >> 10, out)


def decode_express(prev: bytes, cur: bytes) -> list[HQNode]:
    """Nodes of capsule `prev` (32 for an 84-byte 0x82 capsule, 96 for a 132-byte 0x84 one).

    `cur` is the capsule that followed it, whose start angle closes the interpolation. No
    checksum test here: this is the pair decoder; the stream `Decoder` does the validation.
    """
    if len(prev) != len(cur) or len(prev) not in (CAPSULE_LEN, ULTRA_CAPSULE_LEN):
        raise LocalProtocolError(
            f"need two capsules of 84 or 132 bytes, got {len(prev)} and {len(cur)}"
        )
    caps = np.frombuffer(bytes(prev) + bytes(cur), np.uint8).reshape(2, -1)
    decode = decode_capsule_pairs if len(prev) == CAPSULE_LEN else decode_ultra_pairs
    cols = [c[0] for c in decode(caps)]
    return [HQNode(*map(int, row)) for row in zip(*cols, strict=True)]
