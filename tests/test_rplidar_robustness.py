"""RPLIDAR decoder and driver on hostile input: linear hunts, bounded buffers, monotonic times,
errors that say what arrived (issue 10, "Decoders and drivers")."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.drivers.rplidar import DeviceProtocolError, DeviceTimeout, RPLidar
from dcl_hil.drivers.rplidar import protocol as P
from dcl_hil.drivers.rplidar.errors import LocalProtocolError, NoValidData

KIB = 1024


def accounted(dec: P.Decoder) -> bool:
    return dec.bytes_fed == dec.bytes_decoded + dec.rejected_total + dec.buffered


def capsules(n: int, ultra: bool, step_q6: int = 12 * 64) -> bytes:
    """`n` valid consecutive capsules, S = 0, start angles `step_q6` apart."""
    start = (np.arange(n) * step_q6 + 5000) % P.Q6_FULL
    rng = np.random.default_rng(3)
    if ultra:
        d = rng.integers(300, 5000, (n, 96))
        return P.encode_ultra_capsules(start, np.zeros(n, int), d, np.roll(d[:, 0], -1))
    d = rng.integers(300, 5000, (n, 32))
    return P.encode_capsules(start, np.zeros(n, int), d, rng.integers(0, 64, (n, 32)))


@pytest.fixture
def bytes_viewed(monkeypatch):
    """Total bytes the decoder turns into numpy arrays (how often it reads its buffer)."""
    seen = [0]
    real = np.frombuffer

    def counting(buffer, *args, **kwargs):
        seen[0] += len(buffer)
        return real(buffer, *args, **kwargs)

    monkeypatch.setattr(np, "frombuffer", counting)
    return seen


@pytest.mark.parametrize("pattern", ["A5 5A", "A0 50"])
@pytest.mark.parametrize("kind", [0x82, 0x84])
def test_hunting_inside_a_capsule_stream_reads_the_buffer_once(kind, pattern, bytes_viewed):
    """A bad capsule used to copy the rest of the buffer: 32 768 repeats took 1.8 s."""
    dec = P.Decoder()
    dec.feed(P.encode_stream_descriptor(kind), 0.0)
    data = bytes.fromhex(pattern) * (32 * KIB)
    bytes_viewed[0] = 0
    assert dec.feed(data, 1.0) == []
    assert bytes_viewed[0] <= 3 * len(data)
    assert dec.rejected["capsule_checksum"] > 0 and accounted(dec)


def test_sync_pairs_while_hunting_are_no_descriptor():
    """`A5 5A A5 5A A5` read as a multi-response descriptor of 447 044 261-byte records."""
    dec = P.Decoder()
    events = dec.feed(b"\xa5\x5a" * (16 * KIB), 0.0)
    assert events == [] and dec.streaming is None
    assert dec.buffered <= P.DESCRIPTOR_LEN and dec.rejected["descriptor_stream"] > 0
    good = P.encode_response(P.AnswerType.DEVHEALTH, b"\x00\x00\x00")
    assert [type(e) for e in dec.feed(good, 1.0)] == [P.Descriptor, P.Response]
    assert accounted(dec)


@pytest.mark.parametrize(
    ("dtype", "length", "mode", "reason"),
    [
        (0x81, 84, 1, "descriptor_stream"),  # a capsule length for node records
        (0x83, 781, 1, "descriptor_stream"),  # HQ capsules: not an A2's
        (0x30, 4, 0, "descriptor_type"),  # no request is answered with type 0x30
        (0xFF, 1, 0, "descriptor_length"),  # ACC_BOARD_FLAG has 4 bytes (found by the fuzzer)
        (0x04, 3, 0, "descriptor_length"),  # DEVINFO has 20
        (0x20, 2, 0, "descriptor_length"),  # LIDAR_CONF echoes its u32 type first
    ],
)
def test_descriptors_no_a2_request_produces_are_rejected(dtype, length, mode, reason):
    dec = P.Decoder()
    events = dec.feed(P.encode_descriptor(length, mode, dtype) + bytes(8), 0.0)
    assert events == [] and dec.streaming is None
    assert dec.rejected[reason] == 1 and accounted(dec)


@pytest.mark.parametrize(
    ("opening", "data"),
    [
        (b"", b"\xa5\x5a" * (512 * KIB)),
        (P.encode_stream_descriptor(0x84), b"\xa5\x5a" * (512 * KIB)),
        (P.encode_stream_descriptor(0x81), bytes(1 << 20)),
        (P.encode_stream_descriptor(0x82), capsules(8000, ultra=False)),
        (b"", np.random.default_rng(2).integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()),
    ],
    ids=["sync-pairs", "ultra-sync-pairs", "nodes-zeros", "express-valid", "random"],
)
def test_peak_buffered_bytes_stay_under_64_kib(opening, data):
    dec = P.Decoder()
    dec.feed(opening, 0.0)
    dec.feed(data, 1.0)
    assert dec.peak_buffered <= 64 * KIB and accounted(dec)


def test_a_corrupt_capsule_then_a_gap_keeps_scan_times_monotonic():
    """The chain after a bad capsule was dated from the next capsule's spacing, which a 50 ms
    arrival gap stretched back before the samples already published (−35 ms at point 288)."""
    size = P.ULTRA_CAPSULE_LEN
    body = bytearray(capsules(70, ultra=True))
    body[40 * size + 50] ^= 0xFF  # capsule 40 fails its checksum
    dec, asm = P.Decoder(), P.ScanAssembler(min_points=1)
    bt = dec.byte_time
    feeds = [
        (P.encode_stream_descriptor(0x84) + bytes(body[: 40 * size]), 1.0),
        (bytes(body[40 * size : 42 * size]), 1.0 + 2 * size * bt),
        (bytes(body[42 * size :]), 1.0 + 2 * size * bt + 0.05 + 28 * size * bt),
    ]
    scans = []
    for data, t in feeds:
        for ev in dec.feed(data, t):
            if isinstance(ev, P.Nodes):
                scans += asm.push(ev)
    assert scans and dec.rejected["capsule_checksum"] >= 1
    for scan in scans:
        assert np.all(np.diff(scan.t) >= 0)


# --- the driver ------------------------------------------------------------------------------
class ScriptedPort:
    """A port whose device answers every write with `reply(frame)` and, once a request for a scan
    arrived, streams `tail()` bytes forever; a simulated clock moves 20 ms per read, and reading
    past `limit_s` fails."""

    def __init__(self, reply, tail=None, limit_s: float = 30.0) -> None:
        self.reply, self.tail, self.limit_s = reply, tail, limit_s
        self.scanning = False
        self.timeout, self.dtr, self.name = 0.02, False, "scripted"
        self.clock = self  # `RPLidar` reads `port.clock.now` as its time
        self.now = 0.0
        self._out = bytearray()

    def last_arrival_time(self) -> float:
        return self.now

    @property
    def in_waiting(self) -> int:
        return len(self._out)

    def write(self, frame: bytes) -> int:
        self._out += self.reply(bytes(frame))
        self.scanning |= frame[1] in (P.Command.SCAN, P.Command.EXPRESS_SCAN)
        return len(frame)

    def read(self, n: int) -> bytes:
        self.now += 0.02
        if self.now > self.limit_s:
            raise RuntimeError("the driver kept reading past the test's limit")
        if not self._out and self.tail is not None and self.scanning:
            self._out += self.tail()
        data, self._out[:] = bytes(self._out[:n]), self._out[n:]
        return data

    def close(self) -> None:
        pass


def test_garbage_after_a_valid_descriptor_raises_no_valid_data():
    """The scan iterator's timeout only counted silence: endless garbage kept it reading."""
    rng = np.random.default_rng(4)
    descriptor = P.encode_stream_descriptor(0x84)
    info = P.encode_response(P.AnswerType.DEVINFO, bytes([0x28, 28, 1, 7]) + bytes(16))
    replies = {P.Command.EXPRESS_SCAN: descriptor, P.Command.GET_INFO: info}
    port = ScriptedPort(
        lambda f: replies.get(f[1], b""),
        tail=lambda: rng.integers(0, 256, 230, dtype=np.uint8).tobytes(),
    )
    lidar = RPLidar(port, data_timeout=1.0)
    lidar.start_scan(P.ScanMode(3, "Sensitivity", 127.0, 16.0, 0x84), check_health=False)
    with pytest.raises(
        NoValidData, match=r"no valid scan data .*received \d+ bytes, rejected capsule_"
    ):
        list(lidar.iter_scans(5))
    with pytest.raises(DeviceTimeout) as caught:  # a NoValidData is a DeviceTimeout
        list(lidar.iter_scans(5))
    assert caught.value.bytes_received > 0 and sum(caught.value.rejected.values()) > 0


@pytest.mark.parametrize(
    ("reply", "said"),
    [
        (P.encode_response(P.AnswerType.DEVHEALTH, b"\x00\x00\x00"), "DEVHEALTH reply"),
        (P.encode_stream_descriptor(0x84), "scan stream of ULTRA_CAPSULED"),
    ],
)
def test_a_reply_of_the_wrong_kind_is_named(reply, said):
    port = ScriptedPort(lambda f: reply if f[1] == P.Command.GET_INFO else b"")
    lidar = RPLidar(port, timeout=0.2)
    with pytest.raises(DeviceProtocolError, match=f"GET_INFO .* answered with a {said}"):
        lidar.info()


def test_a_query_timeout_says_what_arrived():
    port = ScriptedPort(lambda f: b"\x13\x37" * 40 if f[1] == P.Command.GET_INFO else b"")
    lidar = RPLidar(port, timeout=0.2)
    with pytest.raises(DeviceTimeout, match="received 80 bytes, rejected descriptor_hunt 80"):
        lidar.info()


@pytest.mark.parametrize(
    "make",
    [
        lambda: P.encode_express_scan(300),
        lambda: P.encode_express_scan(3, working_flags=-1),
        lambda: P.encode_lidar_conf(-1),
        lambda: P.encode_lidar_conf(0x71, mode_id=70000),
    ],
)
def test_request_fields_out_of_range_are_local_protocol_errors(make):
    """These raised a bare `struct.error` from the packer."""
    with pytest.raises(LocalProtocolError, match="do not fit"):
        make()


def test_reset_keeps_a_bounded_banner():
    port = ScriptedPort(lambda f: b"", tail=lambda: b"\x00" * 1000)
    port.scanning = True  # the device floods the line whatever is asked
    lidar = RPLidar(port)
    assert len(lidar.reset(boot_time=1.0)) <= 4096
