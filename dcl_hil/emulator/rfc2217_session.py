"""One RFC 2217 client of a served device, safe whatever the peer sends or does.

pyserial's `PortManager` runs the Telnet / RFC 2217 state machine; this module gives it what a
server facing any peer needs around it (pyserial itself is used unchanged):

- `TelnetGuard` subclasses it so malformed input is ignored and counted, never raised: an `IAC SE`
  with no subnegotiation open (pyserial: `TypeError`), a short or out-of-range value (`IAC SB 2C 01
  IAC SE`: `struct.error`), an unknown parity or stop-bit code (`KeyError`), a subnegotiation
  longer than any RFC 2217 one (buffered without bound in pyserial).
- `PortLines` is the device-side port it configures: baud rates a CP210x adapter cannot take are
  refused (pyserial then restores the old rate and tells the client), DTR changes reach the device.
- `Rfc2217Session` never writes to the socket from inside pyserial: replies and device bytes queue
  in a bounded output buffer flushed with non-blocking sends, so a peer that has already gone (a
  port probe, a client that gave up waiting for a busy port) ends its session instead of raising
  `BrokenPipeError`, and a peer that stops reading loses device bytes (counted) as on an overrun
  UART. Host bytes reach the device no faster than the client's line rate; while the input backlog
  is full the socket is not read, so TCP flow control holds the client back.
"""

from __future__ import annotations

import collections
import socket
import struct
from collections.abc import Callable

from serial import rfc2217

from dcl_hil.transport.uart import byte_time

SE = rfc2217.SE[0]
MAX_SUBOPTION = 64  # bytes; the longest RFC 2217 subnegotiation (SET_BAUDRATE) has 6
MIN_BAUD, MAX_BAUD = 300, 3_000_000  # what the RPLIDAR's CP2102N adapter accepts
OUT_CAP = 64 * 1024  # queued bytes to the client before device bytes are dropped
IN_CAP = 512  # host bytes read ahead of the line before the socket is left unread
BURST = 64  # host bytes the line takes at once (a UART FIFO): single requests pass unsplit
READ_CHUNK = 4096
_MALFORMED = (struct.error, TypeError, ValueError, KeyError, IndexError)
_TCP_CLOSE_WAIT = 8  # linux/tcp_states.h: the peer has closed its side


class LineBudget:
    """Host bytes a client's UART has carried by now: the line rate, with a FIFO's burst."""

    def __init__(self, now: float) -> None:
        self._tokens = float(BURST)
        self._t = now

    def take(self, wanted: int, baudrate: int, now: float) -> int:
        """How many of `wanted` bytes may reach the device at `now` (and spend them)."""
        self._tokens = min(float(BURST), self._tokens + (now - self._t) / byte_time(baudrate))
        self._t = now
        n = min(wanted, int(self._tokens))
        self._tokens -= n
        return n

    def refund(self, n: int) -> None:
        """Give back bytes taken but not there to read."""
        self._tokens = min(float(BURST), self._tokens + n)


class PortLines:
    """The device-side serial object `PortManager` reads and writes for one client."""

    def __init__(
        self, baudrate: int, on_dtr: Callable[[bool], None], stats: collections.Counter[str]
    ) -> None:
        self._baudrate = baudrate
        self.bytesize, self.parity, self.stopbits = 8, "N", 1
        self.xonxoff = self.rtscts = self.break_condition = False
        self.rts = False
        self.cts = self.dsr = self.ri = self.cd = False
        self._dtr = False  # a port nobody holds: DTR deasserted, as the device starts
        self._on_dtr = on_dtr
        self._stats = stats
        self.input_flushes = 0

    @property
    def baudrate(self) -> int:
        return self._baudrate

    @baudrate.setter
    def baudrate(self, value: int) -> None:
        if not MIN_BAUD <= value <= MAX_BAUD:
            self._stats["settings_rejected"] += 1
            raise ValueError(f"baud rate {value} outside {MIN_BAUD}..{MAX_BAUD}")
        self._baudrate = int(value)

    @property
    def dtr(self) -> bool:
        return self._dtr

    @dtr.setter
    def dtr(self, level: bool) -> None:
        self._dtr = bool(level)
        self._on_dtr(self._dtr)

    def release(self) -> None:
        """The client has gone: lines return to those of a closed port (DTR, RTS deasserted)."""
        self.rts = False
        if self._dtr:
            self.dtr = False
            self._stats["lines_released"] += 1

    def reset_input_buffer(self) -> None:
        self.input_flushes += 1

    def reset_output_buffer(self) -> None:
        """Bytes already handed to the socket cannot be recalled; nothing else is buffered."""


class TelnetGuard(rfc2217.PortManager):
    """`PortManager` that ignores and counts what it would raise on or buffer without bound."""

    def __init__(
        self, lines: PortLines, connection: Rfc2217Session, stats: collections.Counter[str]
    ) -> None:
        self.stats = stats
        self._oversized = False
        super().__init__(lines, connection)

    def data_of(self, raw: bytes) -> bytes:
        """The serial data in `raw`, Telnet commands applied (or counted, if malformed)."""
        if self.mode == rfc2217.M_NORMAL and self.suboption is None and rfc2217.IAC not in raw:
            return raw
        out = bytearray()
        start = 0
        while start < len(raw):
            end = raw.find(SE, start)  # SE alone: pyserial cannot take one outside a suboption
            if end == start:
                end += 1
                if self.mode == rfc2217.M_IAC_SEEN and self.suboption is None:
                    self.stats["telnet_malformed"] += 1
                    self.mode = rfc2217.M_NORMAL
                    start = end
                    continue
            elif end < 0:
                end = len(raw)
            for byte in self.filter(raw[start:end]):
                out += byte
            if self.suboption is not None and len(self.suboption) > MAX_SUBOPTION:
                self.suboption.clear()  # keep hunting for its IAC SE, but drop the contents
                self._oversized = True
            start = end
        return bytes(out)

    def _telnet_process_subnegotiation(self, suboption: bytes) -> None:
        if self._oversized:
            self._oversized = False
            self.stats["telnet_malformed"] += 1
            return
        if suboption[0:1] != rfc2217.COM_PORT_OPTION:
            self.stats["telnet_ignored"] += 1
            return
        try:
            super()._telnet_process_subnegotiation(suboption)
        except _MALFORMED:
            self.stats["telnet_malformed"] += 1

    def _telnet_process_command(self, command: bytes) -> None:
        self.stats["telnet_ignored"] += 1  # NOP, AYT, BRK …: RFC 2217 uses none of them


class Rfc2217Session:
    """One connected client: its socket, Telnet state, line settings and bounded buffers."""

    def __init__(
        self,
        sock: socket.socket,
        baudrate: int,
        on_dtr: Callable[[bool], None],
        stats: collections.Counter[str],
        now: float,
    ) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        self.stats = stats
        self.alive = True
        self._out = bytearray()
        self._in = bytearray()
        self._budget = LineBudget(now)
        self.lines = PortLines(baudrate, on_dtr, stats)
        self.manager = TelnetGuard(self.lines, self, stats)

    def write(self, data: bytes) -> None:
        """PortManager's connection interface: Telnet replies, queued (sent by `flush`)."""
        self._out += data

    def send_data(self, data: bytes) -> None:
        """Device bytes for the client, Telnet-escaped; dropped and counted if it is not reading."""
        if len(self._out) >= OUT_CAP:
            self.stats["rfc2217_unsent_bytes"] += len(data)
            return
        self._out += data.replace(rfc2217.IAC, rfc2217.IAC_DOUBLED)

    def flush(self) -> None:
        if not self._out or not self.alive:
            return
        try:
            sent = self.sock.send(self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._lost()
            return
        del self._out[:sent]

    def receive(self, now: float) -> bytes:
        """Host data due to the device by `now` (at most what the client's line carried)."""
        if len(self._in) < IN_CAP and len(self._out) < OUT_CAP:
            self._read()
        elif self._peer_closed():
            self.alive = False  # backlogged and gone: `close` counts what it left undelivered
        n = self._budget.take(len(self._in), self.lines.baudrate, now)
        if n == 0:
            return b""
        data = bytes(self._in[:n])
        del self._in[:n]
        return data

    def _read(self) -> None:
        try:
            raw = self.sock.recv(READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._lost()
            return
        if not raw:
            self.alive = False  # orderly close: this service still delivers what the line takes
            return
        self._in += self.manager.data_of(raw)

    def _peer_closed(self) -> bool:
        try:
            info = self.sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 1)
        except OSError:
            return True
        return info[0] == _TCP_CLOSE_WAIT

    def _lost(self) -> None:
        self.stats["rfc2217_clients_lost"] += 1
        self.alive = False

    def close(self) -> None:
        """End the session: lines released, socket closed, unread host bytes counted."""
        self.alive = False
        self.lines.release()
        self.stats["rfc2217_discarded_input"] += len(self._in)
        self._in.clear()
        self.sock.close()
