"""RPLIDAR protocol core: byte-exact frames, captured capsules, resync, peer-bug regressions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dcl_hil.drivers.rplidar import protocol as P
from dcl_hil.drivers.rplidar.errors import LocalProtocolError


@pytest.fixture(scope="module")
def vectors(shared_dir):
    return json.loads((shared_dir / "vectors" / "rplidar_express_capsules.json").read_text())


def caps_of(vectors, key):
    return [bytes.fromhex(h) for h in vectors[key]["capsules_hex"]]


def as_tuple(node):
    return (node["sync_flag"], node["quality"], node["angle_z_q14"], node["dist_mm_q2"])


def stream_nodes(events):
    nodes = [e for e in events if isinstance(e, P.Nodes)]
    fields = ("sync_flag", "quality", "angle_z_q14", "dist_mm_q2")
    cols = [np.concatenate([getattr(n, f) for n in nodes]) for f in fields]
    return list(zip(*(c.tolist() for c in cols), strict=True))


def accounted(dec: P.Decoder) -> bool:
    return dec.bytes_fed == dec.bytes_decoded + dec.rejected_total + dec.buffered


# --- request frames (§11) --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("frame", "expected"),
    [
        (P.encode_request(P.Command.GET_INFO), "A5 50"),
        (P.encode_request(P.Command.GET_HEALTH), "A5 52"),
        (P.encode_request(P.Command.GET_SAMPLERATE), "A5 59"),
        (P.encode_request(P.Command.SCAN), "A5 20"),
        (P.encode_request(P.Command.FORCE_SCAN), "A5 21"),
        (P.encode_request(P.Command.STOP), "A5 25"),
        (P.encode_request(P.Command.RESET), "A5 40"),
        (P.encode_express_scan(0), "A5 82 05 00 00 00 00 00 22"),
        (P.encode_express_scan(1), "A5 82 05 01 00 00 00 00 23"),
        (P.encode_express_scan(2), "A5 82 05 02 00 00 00 00 20"),
        (P.encode_express_scan(3), "A5 82 05 03 00 00 00 00 21"),
        (P.encode_express_scan(4), "A5 82 05 04 00 00 00 00 26"),
        (P.encode_lidar_conf(P.ConfType.SCAN_MODE_COUNT), "A5 84 04 70 00 00 00 55"),
        (P.encode_lidar_conf(P.ConfType.SCAN_MODE_TYPICAL), "A5 84 04 7C 00 00 00 59"),
        (P.encode_lidar_conf(P.ConfType.DESIRED_ROT_FREQ), "A5 84 04 01 00 00 00 24"),
        (P.encode_lidar_conf(0x71, 3), "A5 84 06 71 00 00 00 03 00 55"),
        (P.encode_lidar_conf(0x74, 3), "A5 84 06 74 00 00 00 03 00 50"),
        (P.encode_lidar_conf(0x75, 3), "A5 84 06 75 00 00 00 03 00 51"),
        (P.encode_lidar_conf(0x7F, 3), "A5 84 06 7F 00 00 00 03 00 5B"),
        (P.encode_acc_board_flag(), "A5 FF 04 00 00 00 00 5E"),
        (P.encode_motor_pwm(660), "A5 F0 02 94 02 C1"),
        (P.encode_motor_pwm(600), "A5 F0 02 58 02 0D"),
        (P.encode_motor_pwm(0), "A5 F0 02 00 00 57"),
        (P.encode_motor_pwm(1023), "A5 F0 02 FF 03 AB"),
    ],
)
def test_request_frames_are_byte_exact(frame, expected):
    assert frame == bytes.fromhex(expected)


@pytest.mark.parametrize(("conf", "checksums"), [(0x71, "5657545552"), (0x74, "5352515057")])
def test_conf_request_checksums_for_every_mode_id(conf, checksums):
    got = bytes(P.encode_lidar_conf(conf, i)[-1] for i in range(5))
    assert got == bytes.fromhex(checksums)


def test_payload_only_with_bit7():
    with pytest.raises(LocalProtocolError):
        P.encode_request(P.Command.GET_INFO, b"\x00")
    assert P.encode_request(P.Command.EXPRESS_SCAN, b"") == bytes.fromhex("A5 82 00 27")
    with pytest.raises(LocalProtocolError):
        P.encode_motor_pwm(1024)


# --- request decoding, device role (§2.1, §7.4) ----------------------------------------------
def test_request_decoder_frames_by_bit7_and_drops_bad_checksums():
    dec = P.RequestDecoder()
    good = P.encode_express_scan(3)
    bad = good[:-1] + bytes([good[-1] ^ 1])
    reqs = dec.feed(b"\x00" + P.encode_request(0x50) + bad + good + b"\xa5\x25", 0.0)
    assert [(r.cmd, r.payload) for r in reqs] == [(0x50, b""), (0x82, good[3:8]), (0x25, b"")]
    assert dec.rejected == {"request_hunt": 1, "request_checksum": len(bad)}


def test_bare_express_is_an_incomplete_request():
    dec = P.RequestDecoder()
    assert dec.feed(b"\xa5\x82", 0.0) == []
    # the next two bytes are consumed as size and checksum of that request, not as a new one
    assert dec.feed(b"\xa5\x50", 0.1) == []


def test_partial_request_expires_after_5_s():
    dec = P.RequestDecoder()
    assert dec.feed(b"\xa5\x84\x04\x70", 0.0) == []
    reqs = dec.feed(P.encode_request(0x52), 6.0)
    assert [r.cmd for r in reqs] == [0x52]
    assert dec.rejected["request_timeout"] == 4


# --- descriptors and single responses --------------------------------------------------------
INFO = P.DeviceInfo(0x28, 28, 1, 7, bytes.fromhex("A7D29BC1E8839EF2C0E69EF736601D05"))


def test_info_response_matches_reference_and_prints_serial_byte4_first():
    frame = P.encode_response(P.AnswerType.DEVINFO, INFO.to_bytes())
    expected = "A5 5A 14 00 00 00 04 28 1C 01 07 A7 D2 9B C1 E8 83 9E F2 C0 E6 9E F7 36 60 1D 05"
    assert frame == bytes.fromhex(expected)
    events = P.Decoder().feed(frame, 1.0)
    assert isinstance(events[0], P.Descriptor)
    info = events[1].value
    assert info == INFO
    assert info.serial_hex.startswith("A7D29B")
    assert info.model_name == "A2M8"
    assert info.firmware == (1, 28)


def test_health_error_code_is_little_endian():
    frame = bytes.fromhex("A5 5A 03 00 00 00 06 00 01 00")
    health = P.Decoder().feed(frame, 0.0)[1].value
    assert (health.status, health.error_code) == (0, 1)


def test_descriptor_hunt_finds_a5_a5_5a_and_counts_the_stray():
    dec = P.Decoder()
    frame = P.encode_response(P.AnswerType.DEVHEALTH, b"\x00\x00\x00")
    events = dec.feed(b"\xa5" + frame, 0.0)
    assert [type(e) for e in events] == [P.Descriptor, P.Response]
    assert dec.rejected == {"descriptor_hunt": 1}
    assert accounted(dec)


def test_descriptor_uses_30_bit_length_and_both_mode_bits():
    dec = P.Decoder()
    events = dec.feed(bytes.fromhex("A5 5A 05 01 00 00 20") + bytes(261), 0.0)
    assert events[0].length == 261 and events[0].send_mode == 0
    assert len(events[1].data) == 261
    d = P.Decoder().feed(bytes.fromhex("A5 5A 05 00 00 40 81"), 0.0)[0]
    assert (d.length, d.send_mode, d.data_type) == (5, 1, 0x81)


def test_zero_length_descriptor_is_ignored():
    dec = P.Decoder()
    good = P.encode_response(P.AnswerType.SAMPLE_RATE, bytes.fromhex("FC01FE00"))
    events = dec.feed(bytes.fromhex("A5 5A 00 00 00 00 04") + good, 0.0)
    assert events[1].value == P.SampleRate(508, 254)
    assert dec.rejected == {"zero_length": 7}


def test_conf_reply_value():
    frame = bytes.fromhex("A5 5A 10 00 00 00 20 7F 00 00 00") + b"Sensitivity\0"
    value = P.Decoder().feed(frame, 0.0)[1].value
    assert (value.conf_type, value.as_name()) == (0x7F, "Sensitivity")


# --- standard nodes (§4) ---------------------------------------------------------------------
def test_node_example_from_reference():
    assert P.encode_nodes([1], [15], [90 * 64], [4000]) == bytes.fromhex("3D 01 2D A0 0F")
    assert P.encode_nodes([0], [15], [90 * 64], [4000]) == bytes.fromhex("3E 01 2D A0 0F")
    dec = P.Decoder()
    events = dec.feed(bytes.fromhex("A5 5A 05 00 00 40 81 3D 01 2D A0 0F"), 0.0)
    assert stream_nodes(events) == [(1, 60, (5760 << 8) // 90, 4000)]
    assert events[1].records.tobytes() == bytes.fromhex("3D 01 2D A0 0F")


def synthetic_nodes(n=60, seed=1):
    rng = np.random.default_rng(seed)
    angle = (np.arange(n) * 117 + 50) % P.Q6_FULL
    start = (np.arange(n) % 20) == 0
    q = rng.integers(0, 64, n)
    d = rng.integers(0, 40000, n)
    return P.encode_nodes(start, q, angle, d)


def test_node_stream_resyncs_after_a_stray_byte():
    body = synthetic_nodes()
    clean = stream_nodes(P.Decoder().feed(P.encode_stream_descriptor(0x81) + body, 0.0))
    assert len(clean) == 60
    dirty = body[:52] + b"\x00" + body[52:]  # inside node 10
    dec = P.Decoder()
    got = stream_nodes(dec.feed(P.encode_stream_descriptor(0x81) + dirty, 0.0))
    assert got[:10] == clean[:10]
    assert got[-47:] == clean[-47:]  # back in sync within two records
    assert dec.rejected["node_check"] >= 1
    assert accounted(dec)


def test_node_stream_decodes_the_same_fed_byte_by_byte():
    body = P.encode_stream_descriptor(0x81) + synthetic_nodes()
    whole = stream_nodes(P.Decoder().feed(body, 0.0))
    dec = P.Decoder()
    events = []
    for i in range(len(body)):
        events += dec.feed(body[i : i + 1], i * 1e-4)
    assert stream_nodes(events) == whole


# --- express capsules (§5) -------------------------------------------------------------------
@pytest.mark.parametrize("key", ["legacy_0x82", "ultra_0x84"])
def test_decode_express_reproduces_every_captured_node(vectors, key):
    caps = caps_of(vectors, key)
    for i, expected in enumerate(vectors[key]["expected_nodes_for_pairs"]):
        got = P.decode_express(caps[i], caps[i + 1])
        assert [(n.sync_flag, n.quality, n.angle_z_q14, n.dist_mm_q2) for n in got] == [
            as_tuple(n) for n in expected
        ]


@pytest.mark.parametrize(("key", "atype"), [("legacy_0x82", 0x82), ("ultra_0x84", 0x84)])
def test_stream_decoder_reproduces_captured_nodes(vectors, key, atype):
    dec = P.Decoder()
    events = dec.feed(P.encode_stream_descriptor(atype) + b"".join(caps_of(vectors, key)), 1.0)
    got = stream_nodes(events)
    batch = next(e for e in events if isinstance(e, P.Nodes))
    assert batch.records.tobytes() == b"".join(caps_of(vectors, key)[:4])  # the decoded capsules
    expected = [as_tuple(n) for pair in vectors[key]["expected_nodes_for_pairs"] for n in pair]
    assert got == expected
    assert dec.rejected_total == 0 and accounted(dec)


def test_wrap_inside_a_legacy_capsule_flags_node_12(vectors):
    caps = caps_of(vectors, "legacy_0x82")
    flags = [n.sync_flag for n in P.decode_express(caps[2], caps[3])]
    assert flags.index(1) == 12 and flags.count(1) == 1


def test_dtheta_is_unsigned_and_sample0_sits_at_start_minus_dtheta():
    start_q6 = 100 * 64
    dq3 = np.zeros((2, 32), np.int64)
    dq3[0, 0] = 48  # 6.0°; a sign-magnitude reading would give -2.0° (bit 5 set)
    dist = np.full((2, 32), 1000)
    raw = P.encode_capsules(np.array([start_q6, start_q6 + 640]), [0, 0], dist, dq3)
    nodes = P.decode_express(raw[:84], raw[84:])
    assert nodes[0].angle_z_q14 == P.q6_to_q14(start_q6 - 6 * 64)
    assert nodes[1].angle_z_q14 == P.q6_to_q14(start_q6 + 20)  # one step (10°/32) on, dθ 0
    assert nodes[0].dist_mm_q2 == 4000


def synthetic_stream(n_caps=8, ultra=False, s_at=()):
    start = (np.arange(n_caps) * (12 * 64) + 5000) % P.Q6_FULL
    flags = np.isin(np.arange(n_caps), s_at).astype(int)
    rng = np.random.default_rng(3)
    if ultra:
        d = rng.integers(300, 5000, (n_caps, 96))
        return P.encode_ultra_capsules(start, flags, d, np.roll(d[:, 0], -1)), 132
    d = rng.integers(300, 5000, (n_caps, 32))
    return P.encode_capsules(start, flags, d, rng.integers(0, 64, (n_caps, 32))), 84


@pytest.mark.parametrize("ultra", [False, True])
def test_capsule_stream_resyncs_after_stray_and_truncation(ultra):
    body, size = synthetic_stream(ultra=ultra)
    caps = [body[i : i + size] for i in range(0, len(body), size)]
    atype = 0x84 if ultra else 0x82
    pair = lambda i: [  # noqa: E731
        (n.sync_flag, n.quality, n.angle_z_q14, n.dist_mm_q2)
        for n in P.decode_express(caps[i], caps[i + 1])
    ]
    dirty = caps[0] + caps[1] + caps[2][:40] + b"\x33" + caps[2][40:] + caps[3] + caps[4]
    dirty += caps[5][:-10] + caps[6] + caps[7]
    dec = P.Decoder()
    got = stream_nodes(dec.feed(P.encode_stream_descriptor(atype) + dirty, 0.0))
    assert got == pair(0) + pair(3) + pair(6)
    assert dec.rejected_total == size + 1 + size - 10
    assert accounted(dec)


def test_s_flag_capsule_restarts_the_revolution():
    body, _size = synthetic_stream(n_caps=8, s_at=(0, 4))
    events = P.Decoder().feed(P.encode_stream_descriptor(0x82) + body, 0.0)
    batches = [e for e in events if isinstance(e, P.Nodes)]
    assert [b.restart for b in batches] == [True, True]
    assert [len(b) for b in batches] == [3 * 32, 3 * 32]  # capsule 3 lost its pair


# --- shared numeric models -------------------------------------------------------------------
def test_vbs_round_trip_within_level_resolution():
    d = np.arange(0, 16384)
    back, level = P.vbs_decode(P.vbs_encode(d))
    assert np.all(back <= d) and np.all(d - back < (1 << level))
    assert P.vbs_decode(np.array([511, 512, 1280, 1792, 3328]))[0].tolist() == [
        511,
        512,
        2048,
        4096,
        16384,
    ]


def test_offset_model_values_match_reference_table():
    got = P.angle_offset_deg(np.array([200, 300, 405, 500, 1000, 2000, 4000, 8000, 16000]))
    ref = [1.16, 3.46, 4.64, 5.26, 6.66, 7.33, 7.66, 7.83, 7.94]
    assert np.allclose(got, ref, atol=0.01)


# --- scan assembly ---------------------------------------------------------------------------
def nodes_batch(flags, t0=0.0, restart=False):
    n = len(flags)
    return P.Nodes(
        0x84,
        np.asarray(flags),
        np.full(n, 188),
        np.arange(n) * 10,
        np.full(n, 4000),
        t0 + np.arange(n) * 1e-3,
        restart=restart,
    )


def test_assembler_drops_the_first_partial_and_cuts_at_sync():
    asm = P.ScanAssembler("Boost", min_points=1)
    assert asm.push(nodes_batch([2] * 7)) == []  # no sync yet: partial
    scans = asm.push(nodes_batch([1] + [2] * 9 + [1] + [2] * 4, t0=1.0))
    assert len(scans) == 1 and len(scans[0].t) == 10
    scan = scans[0]
    assert scan.mode == "Boost" and scan.stamp == pytest.approx(1.009)
    assert np.allclose(scan.range, 1.0)
    cw = np.arange(10) * 10 * (np.pi / 2 / 16384)
    assert np.allclose(np.cos(scan.angle), np.cos(-cw)) and np.allclose(
        np.sin(scan.angle), np.sin(-cw)
    )
    assert np.all((scan.angle >= -np.pi) & (scan.angle < np.pi))
    # restart drops the 5 buffered nodes of the open revolution
    assert asm.push(nodes_batch([2] * 3 + [1], restart=True)) == []
    assert len(asm.push(nodes_batch([2] * 5 + [1]))[0].t) == 6
