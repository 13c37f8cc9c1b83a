"""Property tests: any byte stream is decoded or counted, never raises, never hangs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dcl_hil.drivers.rplidar import _decoder
from dcl_hil.drivers.rplidar import protocol as P
from tests.rplidar_support import mutated

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _valid_stream(kind: int, n: int, seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    if kind == 0x81:
        body = P.encode_nodes(
            rng.integers(0, 2, n),
            rng.integers(0, 64, n),
            rng.integers(0, 23040, n),
            rng.integers(0, 65536, n),
        )
    elif kind == 0x82:
        body = P.encode_capsules(
            rng.integers(0, 23040, n),
            rng.integers(0, 2, n),
            rng.integers(0, 16384, (n, 32)),
            rng.integers(0, 64, (n, 32)),
        )
    else:
        d = rng.integers(0, 16000, (n, 96))
        body = P.encode_ultra_capsules(rng.integers(0, 23040, n), rng.integers(0, 2, n), d, d[:, 0])
    return P.encode_stream_descriptor(kind) + body


def _feed_all(data: bytes, cuts: list[int]) -> P.Decoder:
    dec = P.Decoder()
    bounds = sorted({0, len(data), *(c % (len(data) + 1) for c in cuts)})
    for i, (a, b) in enumerate(itertools.pairwise(bounds)):
        events = dec.feed(data[a:b], float(i))
        for ev in events:
            assert isinstance(ev, P.Descriptor | P.Response | P.Nodes)
        assert dec.bytes_fed == dec.bytes_decoded + dec.rejected_total + dec.buffered
    return dec


@FAST
@given(st.binary(max_size=2000), st.lists(st.integers(0, 4000), max_size=8))
def test_random_bytes_are_decoded_or_counted(data, cuts):
    dec = _feed_all(data, cuts)
    assert dec.buffered <= max(P.ULTRA_CAPSULE_LEN, P.MAX_SINGLE_RESPONSE + P.DESCRIPTOR_LEN)


@FAST
@given(
    st.sampled_from([0x81, 0x82, 0x84]),
    st.integers(1, 12),
    st.integers(0, 2**16),
    st.lists(
        st.tuples(st.integers(0, 10**6), st.integers(0, 255), st.sampled_from("xdi")), max_size=6
    ),
    st.lists(st.integers(0, 4000), max_size=6),
)
def test_mutated_streams_are_decoded_or_counted(kind, n, seed, mutations, cuts):
    data = mutated(_valid_stream(kind, n, seed), mutations)
    _feed_all(data, cuts)


@FAST
@given(
    st.sampled_from([0x81, 0x82, 0x84]),
    st.integers(2, 10),
    st.integers(0, 2**16),
    st.lists(st.integers(0, 4000), max_size=10),
)
def test_chunking_does_not_change_the_nodes(kind, n, seed, cuts):
    data = _valid_stream(kind, n, seed)

    def nodes(dec_events):
        batches = [e for e in dec_events if isinstance(e, P.Nodes)]
        return [
            np.concatenate([b.angle_z_q14 for b in batches] or [np.zeros(0)]).tolist(),
            np.concatenate([b.dist_mm_q2 for b in batches] or [np.zeros(0)]).tolist(),
        ]

    whole = nodes(P.Decoder().feed(data, 0.0))
    dec = P.Decoder()
    events = []
    bounds = sorted({0, len(data), *(c % (len(data) + 1) for c in cuts)})
    for a, b in itertools.pairwise(bounds):
        events += dec.feed(data[a:b], 0.0)
    assert nodes(events) == whole
    assert dec.rejected_total == 0


@FAST
@given(st.binary(max_size=600))
def test_request_decoder_never_raises(data):
    dec = P.RequestDecoder()
    reqs = dec.feed(data, 0.0)
    framed = sum(2 + (len(r.payload) + 2 if r.cmd & 0x80 else 0) for r in reqs)
    assert framed + sum(dec.rejected.values()) + len(dec._buf) == len(data)


def _pyrplidar_nodes(prev: bytes, cur: bytes):
    import pyrplidar_protocol as pp

    kind = pp.PyRPlidarScanCapsule if len(prev) == 84 else pp.PyRPlidarScanUltraCapsule
    nodes = kind._parse_capsule(kind(prev), kind(cur))
    return [(n.start_flag, n.quality, n.angle_z_q14, n.dist_mm_q2) for n in nodes]


@FAST
@given(st.sampled_from([84, 132]), st.binary(min_size=132 * 2, max_size=132 * 2))
def test_pair_decoder_matches_an_independent_scalar_implementation(size, raw):
    """Differential test against pyrplidar's scalar port of the SDK algorithm, on arbitrary
    capsule contents (any start angles, spans, distances, predictions and offsets)."""
    prev, cur = raw[:size], raw[size : 2 * size]
    ours = [
        (n.sync_flag, n.quality, n.angle_z_q14, n.dist_mm_q2) for n in P.decode_express(prev, cur)
    ]
    assert ours == _pyrplidar_nodes(prev, cur)


@FAST
@given(st.lists(st.binary(min_size=5, max_size=5), min_size=1, max_size=40))
def test_node_decoder_matches_the_rplidar_package_on_valid_nodes(records):
    """Differential test against `rplidar._process_scan` for every record it accepts."""
    import rplidar

    accepted = []
    for rec in records:
        try:
            new_scan, quality, angle, dist = rplidar._process_scan(rec)
        except rplidar.RPLidarException:
            continue
        if angle < 360.0:  # rplidar does not range-check; a real device never sends more
            accepted.append(
                (rec, (int(new_scan), quality << 2, (int(angle * 64) << 8) // 90, dist))
            )
    dec = P.Decoder()
    body = b"".join(rec for rec, _ in accepted)
    events = dec.feed(P.encode_stream_descriptor(0x81) + body, 0.0)
    nodes = [e for e in events if isinstance(e, P.Nodes)]
    got = [
        (int(s), int(q), int(a), int(d) / 4.0)
        for n in nodes
        for s, q, a, d in zip(n.sync_flag, n.quality, n.angle_z_q14, n.dist_mm_q2, strict=True)
    ]
    assert got == [want for _, want in accepted]


@FAST
@given(
    st.sampled_from([0x82, 0x84]),
    st.integers(1, 4),
    st.integers(0, 2**16),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=6),
)
def test_the_capsule_check_reads_alike_on_bytes_and_on_arrays(kind, n, seed, flips):
    """`capsule_ok` is one expression for the in-sync walk (bytes, one offset) and the hunt
    (arrays, every offset): both agree at every offset with the XOR of §5.1 written out."""
    from dcl_hil.drivers.rplidar._checksum import prefix_xor
    from dcl_hil.drivers.rplidar._records import capsule_ok

    raw = bytearray(_valid_stream(kind, n, seed)[7:])
    for at, value in flips:
        raw[at % len(raw)] = value
    raw = bytes(raw)
    size = P.CAPSULE_LEN if kind == 0x82 else P.ULTRA_CAPSULE_LEN
    arr = np.frombuffer(raw, np.uint8)
    prefix = prefix_xor(arr)
    offsets = np.arange(len(raw) - size + 1)
    at_once = capsule_ok(arr, prefix, offsets, size).tolist()
    one_by_one = [bool(capsule_ok(raw, prefix.tobytes(), int(p), size)) for p in offsets]
    written_out = []
    for p in offsets:
        c = 0
        for b in raw[p + 2 : p + size]:
            c ^= b
        written_out.append(raw[p] == 0xA0 | (c & 0xF) and raw[p + 1] == 0x50 | (c >> 4))
    assert at_once == one_by_one == written_out
    assert sum(written_out) >= (n if not flips else 0)


def _decode_with(data: bytes, cuts: list[int], small: int, monkeypatch) -> tuple:
    """Everything a capsule stream decodes to, with batches of up to `small` capsules decoded
    lazily (`_decoder._SMALL_BATCH`) and larger ones at once."""
    monkeypatch.setattr(_decoder, "_SMALL_BATCH", small)
    dec, asm = P.Decoder(), P.ScanAssembler("x", min_points=1)
    batches, scans = [], []
    bounds = sorted({0, len(data), *(c % (len(data) + 1) for c in cuts)})
    for i, (a, b) in enumerate(itertools.pairwise(bounds)):
        for ev in dec.feed(data[a:b], 0.01 * (i + 1)):
            if isinstance(ev, P.Nodes):
                batches.append(ev)
                scans.extend(asm.push(ev))
    for b in batches:
        assert b.starts == np.flatnonzero(b.sync_flag & 1).tolist()
    columns = ("sync_flag", "quality", "angle_z_q14", "dist_mm_q2", "t")
    nodes = [[b.restart, b.rejected_bytes, b.records.tobytes()] for b in batches]
    for row, b in zip(nodes, batches, strict=True):
        row.extend(getattr(b, c).tolist() for c in columns)
    fields = ("angle", "range", "quality", "t")
    revolutions = [
        (s.stamp, s.rejected_bytes, *(getattr(s, f).tolist() for f in fields)) for s in scans
    ]
    counters = (dict(dec.rejected), dec.bytes_decoded, dec.capsules_unpaired, dec.buffered)
    return nodes, revolutions, counters, asm.scans_dropped


@FAST
@given(
    st.sampled_from([0x82, 0x84]),
    st.integers(2, 16),
    st.integers(0, 2**16),
    st.lists(
        st.tuples(st.integers(0, 10**6), st.integers(0, 255), st.sampled_from("xdi")), max_size=4
    ),
    st.lists(st.integers(0, 4000), max_size=12),
)
def test_small_and_large_capsule_batches_decode_alike(kind, n, seed, mutations, cuts):
    """Lazy decoding (small batches, decoded per revolution in `materialize`) and eager
    decoding give the same batches, times, scans and counters, bit for bit."""
    data = mutated(_valid_stream(kind, n, seed), mutations)  # random S flags: restarts included
    with pytest.MonkeyPatch.context() as mp:
        lazy = _decode_with(data, cuts, 10**6, mp)
        eager = _decode_with(data, cuts, 0, mp)
    assert lazy == eager


@FAST
@given(st.sampled_from([0x82, 0x84]), st.integers(1, 5), st.integers(0, 2**16))
def test_every_encoded_capsule_carries_the_xor_of_its_bytes(kind, m, seed):
    """The encoders' checksum nibbles (computed from 32-bit words) are the XOR of bytes 2.. of
    each capsule written out (§5.1), for a batch of capsules and for the mock's one-row form."""
    from dcl_hil.drivers.rplidar._records import encode_ultra_rows

    rng = np.random.default_rng(seed)
    start, flags = rng.integers(0, 23040, m), rng.integers(0, 2, m)
    if kind == 0x82:
        raw = P.encode_capsules(
            start, flags, rng.integers(0, 16384, (m, 32)), rng.integers(0, 64, (m, 32))
        )
        size = P.CAPSULE_LEN
    else:
        d = rng.integers(0, 16000, (m, 96))
        raw = P.encode_ultra_capsules(start, flags, d, rng.integers(0, 16000, m))
        row = np.concatenate([d[0], [d[0, 0]]])
        one = encode_ultra_rows(start[:1], flags[:1], row, in_range=True)
        raw += one
        size = P.ULTRA_CAPSULE_LEN
    assert len(raw) % size == 0 and len(raw) // size >= m
    for p in range(0, len(raw), size):
        c = 0
        for b in raw[p + 2 : p + size]:
            c ^= b
        assert raw[p] == 0xA0 | (c & 0xF) and raw[p + 1] == 0x50 | (c >> 4)
