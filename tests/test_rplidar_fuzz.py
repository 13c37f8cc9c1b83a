"""Fuzzing every RPLIDAR decoder: each byte (or node) fed is accounted for after every feed, and
valid records after garbage decode once the decoder has resynchronized."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dcl_hil.drivers.rplidar import protocol as P
from dcl_hil.drivers.rplidar._assembler import MAX_REVOLUTION
from tests.rplidar_support import mutated

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
PEAK = 64 * 1024

# pieces a hostile stream is made of
NOISE = st.one_of(
    st.binary(max_size=300),
    st.integers(1, 200).map(lambda n: b"\xa5\x5a" * n),
    st.integers(1, 200).map(lambda n: b"\xa0\x50" * n),
    st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 255)).map(
        lambda w: b"\xa5\x5a" + w[0].to_bytes(4, "little") + bytes([w[1]])
    ),
)


def records(kind: int, n: int, seed: int) -> list[bytes]:
    """`n` valid records of a stream type, S = 0 (no restarts), one revolution's worth apart."""
    rng = np.random.default_rng(seed)
    if kind == 0x81:
        body = P.encode_nodes(
            np.zeros(n, int),
            rng.integers(0, 64, n),
            rng.integers(0, 23040, n),
            rng.integers(1, 9999, n),
        )
        size = P.NODE_LEN
    elif kind == 0x82:
        start = (np.arange(n) * 700 + int(rng.integers(0, 23040))) % P.Q6_FULL
        d, dq = rng.integers(0, 16384, (n, 32)), rng.integers(0, 64, (n, 32))
        body, size = P.encode_capsules(start, np.zeros(n, int), d, dq), P.CAPSULE_LEN
    else:
        start = (np.arange(n) * 700 + int(rng.integers(0, 23040))) % P.Q6_FULL
        d = rng.integers(0, 16000, (n, 96))
        body = P.encode_ultra_capsules(start, np.zeros(n, int), d, np.roll(d[:, 0], -1))
        size = P.ULTRA_CAPSULE_LEN
    return [body[i : i + size] for i in range(0, len(body), size)]


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    bounds = sorted({0, len(data), *(c % (len(data) + 1) for c in cuts)})
    return [data[a:b] for a, b in itertools.pairwise(bounds)]


@FUZZ
@given(
    st.sampled_from([0x81, 0x82, 0x84]),
    st.lists(st.one_of(NOISE, st.integers(1, 6)), max_size=10),
    st.integers(0, 2**16),
    st.lists(st.integers(0, 20000), max_size=10),
    st.booleans(),
)
@example(0x81, [bytes.fromhex("a55a01000000ff")], 0, [], False)  # ACC_BOARD_FLAG of 1 byte
def test_decoder_accounts_for_every_byte_and_resyncs(kind, pieces, seed, cuts, open_first):
    """Valid runs of records between any noise: the bytes balance after every feed, the buffer
    stays bounded, and the records of the last run after the noise decode (all but the few a
    resync may need)."""
    tail = records(kind, 12, seed)
    data = bytearray(P.encode_stream_descriptor(kind) if open_first else b"")
    for i, piece in enumerate(pieces):
        data += piece if isinstance(piece, bytes) else b"".join(records(kind, piece, seed + i))
    data += P.encode_stream_descriptor(kind) if not open_first else b""
    data += b"".join(tail)
    dec = P.Decoder()
    decoded: list[bytes] = []
    for i, chunk in enumerate(chunked(bytes(data), cuts)):
        for ev in dec.feed(chunk, 0.01 * i):
            if isinstance(ev, P.Nodes):
                decoded.append(ev.records.tobytes())
        assert dec.bytes_fed == dec.bytes_decoded + dec.rejected_total + dec.buffered
        assert dec.peak_buffered <= PEAK
    got = b"".join(decoded)
    lost = 4 if kind == 0x81 else 2  # a resync may start a few records late; the last is unpaired
    for rec in tail[lost:-1]:
        assert rec in got


@FUZZ
@given(
    st.lists(
        st.one_of(
            st.sampled_from(
                [
                    P.encode_request(P.Command.GET_INFO),
                    P.encode_request(P.Command.STOP),
                    P.encode_express_scan(3),
                    P.encode_motor_pwm(660),
                    P.encode_lidar_conf(P.ConfType.SCAN_MODE_NAME, 2),
                ]
            ),
            st.binary(max_size=300),
            st.integers(1, 100).map(lambda n: b"\xa5\x82" * n),
        ),
        max_size=12,
    ),
    st.lists(st.integers(0, 4000), max_size=8),
)
def test_request_decoder_accounts_for_every_byte_and_resyncs(pieces, cuts):
    """After any bytes, a pause longer than the request timeout, then valid requests: every
    byte balances after every feed, and the requests after the pause all decode."""
    dec = P.RequestDecoder()
    for chunk in chunked(b"".join(pieces), cuts):
        dec.feed(chunk, 0.0)
        assert dec.bytes_fed == dec.bytes_decoded + sum(dec.rejected.values()) + dec.buffered
        assert dec.buffered <= 4 + 255
    after = [P.encode_request(P.Command.GET_HEALTH), P.encode_express_scan(2)]
    reqs = dec.feed(b"".join(after), P.REQUEST_TIMEOUT_S + 1.0)
    assert [r.cmd for r in reqs] == [P.Command.GET_HEALTH, P.Command.EXPRESS_SCAN]
    assert dec.bytes_fed == dec.bytes_decoded + sum(dec.rejected.values()) + dec.buffered


BATCH = st.tuples(
    st.lists(st.sampled_from([1, 2, 2, 2, 2, 2, 2]), min_size=0, max_size=400),
    st.booleans(),
    st.floats(0.0, 0.2),
)


@FUZZ
@given(st.lists(BATCH, max_size=30), st.integers(1, 20))
def test_scan_assembler_accounts_for_every_node(batches, min_points):
    """Every node pushed is published, buffered or dropped by reason; the partial revolution
    stays bounded; scan times never go backwards when node times do not."""
    asm = P.ScanAssembler(min_points=min_points)
    t0 = 0.0
    for flags, restart, gap in batches:
        n = len(flags)
        t = t0 + gap + np.arange(n) * 1e-4
        t0 = float(t[-1]) if n else t0 + gap
        nodes = P.Nodes(
            0x84,
            np.array(flags, np.uint8),
            np.full(n, 188),
            np.arange(n) * 7,
            np.full(n, 99),
            t,
            restart=restart,
        )
        for scan in asm.push(nodes):
            assert np.all(np.diff(scan.t) >= 0)
        total = asm.nodes_published + asm.buffered + sum(asm.dropped.values())
        assert asm.nodes_pushed == total
        assert asm.buffered <= MAX_REVOLUTION


def test_scan_assembler_drops_a_revolution_that_never_ends():
    asm = P.ScanAssembler()
    asm.push(P.Nodes(0x84, np.array([1]), np.ones(1), np.zeros(1), np.ones(1), np.zeros(1)))
    n = 4096
    for i in range(MAX_REVOLUTION // n + 1):
        t = i + np.arange(n) * 1e-6
        asm.push(P.Nodes(0x84, np.full(n, 2), np.ones(n), np.zeros(n), np.ones(n), t))
    assert asm.buffered <= MAX_REVOLUTION and asm.dropped["overflow"] > MAX_REVOLUTION


MUTATION = st.tuples(st.integers(0, 10**6), st.integers(0, 255), st.sampled_from("xdi"))


@FUZZ
@given(
    st.sampled_from([0x82, 0x84]),
    st.integers(2, 60),
    st.integers(0, 2**16),
    st.lists(MUTATION, max_size=5),
    st.lists(st.integers(0, 20000), max_size=10),
    st.lists(st.floats(0.0, 0.2), min_size=1, max_size=10),
)
def test_scan_sample_times_never_go_backwards(kind, n, seed, mutations, cuts, gaps):
    """Any corruption, any chunking, any arrival gaps: times within a scan are non-decreasing."""
    rng = np.random.default_rng(seed)
    data = mutated(P.encode_stream_descriptor(kind) + b"".join(records(kind, n, seed)), mutations)
    dec, asm = P.Decoder(), P.ScanAssembler(min_points=1)
    t = 1.0
    for i, chunk in enumerate(chunked(data, cuts + rng.integers(0, 4000, 3).tolist())):
        t += len(chunk) * dec.byte_time + gaps[i % len(gaps)]
        for ev in dec.feed(chunk, t):
            if isinstance(ev, P.Nodes):
                for scan in asm.push(ev):
                    assert np.all(np.diff(scan.t) >= 0)
