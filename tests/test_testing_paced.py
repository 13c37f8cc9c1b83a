"""`PacedLine`, the core of `hil://`, with explicit times: bytes readable exactly when the line has
delivered them, the device hearing each host byte on time, mismatched rates garbled as a UART
garbles them, and a host that stops reading losing what its tty cannot hold (counted)."""

from __future__ import annotations

import pytest

from dcl_hil.testing.paced import INPUT_BUFFER, PacedLine
from dcl_hil.transport.uart import resample

BAUD = 115200
BYTE = 10 / BAUD


class Talker:
    """Puts `burst` bytes on its UART at t = 0 and echoes each host byte `delay` s after it."""

    baudrate = BAUD

    def __init__(self, burst: bytes = b"", delay: float = 1e-3) -> None:
        self.out = [(0.0, burst)] if burst else []
        self.heard: list[tuple[bytes, float]] = []
        self.delay = delay
        self.dtr: list[tuple[bool, float]] = []

    def receive(self, data: bytes, t: float) -> None:
        self.heard.append((data, t))
        self.out.append((t + self.delay, data))

    def transmit(self, t: float):
        due = [c for c in self.out if c[0] <= t]
        self.out = [c for c in self.out if c[0] > t]
        return due

    def set_dtr(self, level: bool, t: float) -> None:
        self.dtr.append((level, t))


def test_bytes_are_readable_when_the_line_has_delivered_them():
    line = PacedLine(Talker(bytes(range(100))))
    for k in (1, 10, 57, 100):
        line.advance(k * BYTE - 1e-7)
        assert line.in_waiting == k - 1  # the k-th byte's stop bit is not in yet
        line.advance(k * BYTE + 1e-7)
        assert line.in_waiting == k
    assert line.read(1000) == bytes(range(100))
    line.advance(1.0)
    assert line.in_waiting == 0


def test_the_device_hears_each_host_byte_at_its_arrival_time():
    dev = Talker()
    line = PacedLine(dev)
    line.advance(0.5)
    done = line.write(b"\xa5\x50", 0.5)
    assert done == pytest.approx(0.5 + 2 * BYTE)
    line.advance(2.0)  # one long wait by the host: still heard byte by byte, on time
    assert [d for d, _ in dev.heard] == [b"\xa5", b"\x50"]
    assert [t for _, t in dev.heard] == pytest.approx([0.5 + BYTE, 0.5 + 2 * BYTE])
    assert line.read(10) == b"\xa5\x50"


def test_a_host_at_another_rate_reads_and_sends_what_a_uart_decodes():
    burst = bytes(range(40, 140))
    line = PacedLine(Talker(burst), baudrate=57600)
    line.advance(1.0)
    assert line.read(1000) == resample(burst, BAUD, 57600) != burst
    dev = Talker()
    line = PacedLine(dev, baudrate=9600)
    line.write(b"\x00\x29", 0.0)
    line.advance(1.0)
    assert b"".join(d for d, _ in dev.heard) == resample(b"\x00\x29", 9600, BAUD)


def test_a_baud_change_applies_to_bytes_sent_after_it():
    dev = Talker(delay=0.1)
    line = PacedLine(dev)
    line.write(b"AB", 0.0)
    line.set_baudrate(57600, 0.05)  # the echo leaves the device at 0.1 s: read at 57600
    line.advance(1.0)
    # (the device echoes byte by byte: each chunk is garbled on its own)
    assert line.read(100) == resample(b"A", BAUD, 57600) + resample(b"B", BAUD, 57600)


def test_a_host_that_stops_reading_keeps_a_ttys_worth_and_the_rest_is_counted():
    burst = bytes(INPUT_BUFFER + 1000)
    line = PacedLine(Talker(burst))
    line.advance(len(burst) * BYTE + 0.01)
    assert line.in_waiting == INPUT_BUFFER
    assert line.stats()["overrun_bytes"] == 1000
    assert line.stats()["bytes_to_host"] == INPUT_BUFFER


def test_closing_loses_what_the_device_sends_and_reset_keeps_bytes_in_flight():
    line = PacedLine(Talker(bytes(50)))
    line.advance(10 * BYTE + 1e-7)
    line.reset_input()  # 10 arrived and are discarded; 40 are still on the line
    line.advance(1.0)
    assert line.in_waiting == 40
    assert line.stats()["discarded_input_bytes"] == 10
    line.disconnect()
    line.write(b"x", 1.0)
    line.advance(2.0)  # the echo comes back to a closed port
    assert line.in_waiting == 0


def test_dtr_reaches_the_device_at_its_time():
    dev = Talker()
    line = PacedLine(dev)
    line.set_dtr(True, 0.25)
    assert dev.dtr == [(True, 0.25)]
