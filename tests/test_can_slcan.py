"""The SLCAN adapter mock on a pty, driven by a raw client: command replies, frames both ways."""

from __future__ import annotations

import os
import select
import time
import tty

import can
import pytest

from dcl_hil.drivers.encoder import can_codec
from firmware_mocks.slcan_adapter import SlcanAdapter, frame_line, parse_frame

pytestmark = pytest.mark.realtime


@pytest.fixture
def adapter_and_client():
    adapter = SlcanAdapter()
    fd = os.open(adapter.path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    yield adapter, fd
    os.close(fd)
    adapter.close()


def talk(adapter, fd, text: bytes, expect: int) -> tuple[bytes, list[can.Message]]:
    """Write `text`, service the adapter until `expect` reply bytes came back (≤ 2 s)."""
    os.write(fd, text)
    reply, frames = b"", []
    deadline = time.monotonic() + 2.0
    while len(reply) < expect and time.monotonic() < deadline:
        frames += adapter.service(1.5)
        if select.select([fd], [], [], 0.005)[0]:
            reply += os.read(fd, 256)
    return reply, frames


def test_open_sequence_as_python_can_sends_it(adapter_and_client):
    adapter, fd = adapter_and_client
    reply, _ = talk(adapter, fd, b"C\rS6\r\rO\rO\r", 5)
    assert reply == b"\r" * 5
    assert (adapter.is_open, adapter.bitrate, adapter.errors) == (True, 500_000, 0)


def test_version_serial_and_status(adapter_and_client):
    adapter, fd = adapter_and_client
    assert talk(adapter, fd, b"V\rN\rF\r", 16)[0] == b"V1013\rNEMU1\rF00\r"


def test_host_frames_are_acknowledged_and_handed_to_the_bus(adapter_and_client):
    adapter, fd = adapter_and_client
    talk(adapter, fd, b"S6\rO\r", 2)
    reply, frames = talk(adapter, fd, b"t7E020102\rT000001233AABBCC\r", 4)
    assert reply == b"z\rZ\r"
    assert [(f.arbitration_id, f.is_extended_id, bytes(f.data)) for f in frames] == [
        (0x7E0, False, b"\x01\x02"),
        (0x123, True, b"\xaa\xbb\xcc"),
    ]
    assert frames[0].timestamp == 1.5


def test_bus_frames_go_out_as_t_lines_only_while_open_at_the_bus_bitrate(adapter_and_client):
    adapter, fd = adapter_and_client
    msg = can_codec.encode_ticks(980, -980, 7, 12.5e-3)
    assert not adapter.deliver(msg)  # channel closed
    talk(adapter, fd, b"S5\rO\r", 2)  # 250 kbit/s on a 500 kbit/s bus
    assert not adapter.deliver(msg)
    talk(adapter, fd, b"C\rS6\rO\r", 3)
    assert adapter.deliver(msg)
    deadline = time.monotonic() + 2
    line = b""
    while not line.endswith(b"\r") and time.monotonic() < deadline:
        if select.select([fd], [], [], 0.01)[0]:
            line += os.read(fd, 64)
    assert line == b"t1208D403002CFCFF0719\r"


def test_errors_are_answered_with_bell_and_counted(adapter_and_client):
    adapter, fd = adapter_and_client
    reply, _ = talk(adapter, fd, b"O\rt1232AABB\rS6\rL\rt1232AABB\rS5\rQ\rt12\r", 8)
    # O before a bitrate, t while closed, t in listen-only, S while open, unknown, malformed
    assert reply == b"\a\a\r\r\a\a\a\a"
    assert adapter.errors == 6


def test_a_closing_client_closes_the_channel(adapter_and_client):
    adapter, fd = adapter_and_client
    talk(adapter, fd, b"S6\rO\r", 2)
    os.close(fd)
    adapter.service(0.0)
    assert not adapter.is_open
    fd2 = os.open(adapter.path, os.O_RDWR | os.O_NOCTTY)  # re-openable while the master lives
    os.close(fd2)
    os.dup2(os.open(adapter.path, os.O_RDWR | os.O_NOCTTY), fd)  # keep the fixture's fd valid


def test_frame_line_and_parse_frame_are_inverse():
    for msg in (
        can.Message(arbitration_id=0x120, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE, data=b"\x01", is_extended_id=True),
    ):
        back = parse_frame(frame_line(msg)[:-1].decode())
        assert back.equals(msg, timestamp_delta=None)


def test_link_follows_the_pty_refuses_a_file_and_goes_away_on_close(tmp_path):
    link = tmp_path / "slcan0"
    link.symlink_to("/dev/null")  # a stale link from a killed run is replaced
    with SlcanAdapter(link=link) as adapter:
        assert os.readlink(link) == adapter.path
        fd = os.open(link, os.O_RDWR | os.O_NOCTTY)  # clients open the link
        tty.setraw(fd)
        assert talk(adapter, fd, b"V\r", 6)[0] == b"V1013\r"
        os.close(fd)
    assert not os.path.lexists(link)
    (tmp_path / "file").write_text("mine")
    with pytest.raises(FileExistsError, match="not a symlink"):
        SlcanAdapter(link=tmp_path / "file")
    assert (tmp_path / "file").read_text() == "mine"
