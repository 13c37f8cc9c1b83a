"""Serve a firmware mock in real time on the endpoints a real program opens: a pty and RFC 2217.

The mock is a `SerialDevice` (explicit times, no threads). `SerialEndpoint.service(now)` moves bytes
both ways: host bytes from the pty or the RFC 2217 socket go to `device.receive`; what the device
puts on its UART goes through a `TimedWire`, so a client never receives faster than the line rate
and every byte leaves at the time the wire model gives it. `RealtimeLoop` calls the services at
absolute times on the monotonic clock (never accumulated relative sleeps).

Line settings follow the client, as on hardware:
- RFC 2217 carries baud rate and DTR in-band; `serial.rfc2217.PortManager` applies them to a
  device-side port object (`rfc2217_session.PortLines`), and DTR changes reach `device.set_dtr`.
- A pty has no modem lines; its baud rate is read from the master with TCGETS2 (the only reliable
  way: the Slamtec SDK sets every rate through BOTHER).
- A client at another baud rate than the device reads what a mismatched UART decodes
  (`transport.uart.resample`), and the device reads garbage from it likewise.
- Host bytes reach the device at most at the client's line rate (a FIFO's burst at once), so a
  client flooding requests is held back by flow control instead of queueing work without bound.

Every client is a stranger: `rfc2217_session` keeps pyserial's Telnet handling from raising on
malformed input or writing to a socket whose peer has gone, and bounds every per-client buffer.
When an RFC 2217 client goes, DTR returns to a closed port's level, so the next client of either
endpoint finds the device as a freshly opened port would. `SerialEndpoint.stats()` counts it all.
"""

from __future__ import annotations

import collections
import errno
import fcntl
import json
import os
import pathlib
import select
import socket
import struct
import time
import tty
from collections.abc import Callable

from dcl_hil.emulator.rfc2217_session import READ_CHUNK, LineBudget, Rfc2217Session
from dcl_hil.transport.lockstep import LINE_BACKLOG_S  # the same UART FIFO as in lockstep
from dcl_hil.transport.uart import resample
from dcl_hil.transport.wire import TimedWire
from firmware_mocks.device import SerialDevice

# struct termios2 { tcflag_t c_iflag, c_oflag, c_cflag, c_lflag; cc_t c_line; cc_t c_cc[19];
#                   speed_t c_ispeed, c_ospeed; }  -- 44 bytes on Linux.
_TERMIOS2 = struct.Struct("4I B 19s 2I")
_TCGETS2 = (2 << 30) | (_TERMIOS2.size << 16) | (ord("T") << 8) | 0x2A
LISTEN_BACKLOG = 64  # clients waiting for a busy port (beyond it, their SYNs are retried)
STAT_KEYS = (
    "pty_clients",  # times a client opened the pty
    "pty_unsent_bytes",  # device bytes the pty client did not read in time (overrun)
    "rfc2217_clients",  # RFC 2217 sessions accepted (probes included)
    "rfc2217_clients_lost",  # sessions ended by a socket error (reset, broken pipe)
    "rfc2217_accept_errors",  # accept() failures other than "nobody waiting"
    "rfc2217_unsent_bytes",  # device bytes dropped: the client stopped reading
    "rfc2217_discarded_input",  # host bytes a client left unsent to the device when it went
    "telnet_malformed",  # malformed subnegotiations, IAC SE without IAC SB, oversized ones
    "telnet_ignored",  # Telnet commands and options RFC 2217 does not use
    "settings_rejected",  # line settings outside what the adapter takes (baud rate)
    "lines_released",  # times DTR was left asserted by a client that went
    "line_overrun_bytes",  # device output beyond what the line carries (LINE_BACKLOG_S)
)


def pty_baudrate(master_fd: int) -> int | None:
    """The baud rate a client set on the pty (TCGETS2 `c_ospeed`), or None if unreadable."""
    buf = bytearray(_TERMIOS2.size)
    try:
        fcntl.ioctl(master_fd, _TCGETS2, buf)
    except OSError:
        return None
    return _TERMIOS2.unpack(bytes(buf))[-1] or None


class SerialEndpoint:
    """One `SerialDevice` served on a pty and/or RFC 2217 at `host` (loopback by default).

    One RFC 2217 client holds the port at a time; others wait in the listen queue, as for a
    serial port already open. Whatever a client does (probe and close at once, send Telnet
    garbage, stop reading, vanish mid-scan) costs only its own session; what went wrong is
    counted in `stats`.
    """

    def __init__(
        self,
        device: SerialDevice,
        *,
        pty: bool = True,
        rfc2217_port: int | None = 0,
        host: str = "127.0.0.1",
    ) -> None:
        self.device = device
        self._now = 0.0
        self._wire_pty = TimedWire(device.baudrate)
        self._wire_rfc = TimedWire(device.baudrate)
        self.bytes_to_host = 0
        self.bytes_from_host = 0
        self.counters: collections.Counter[str] = collections.Counter()
        self.endpoints: dict[str, str] = {}
        self._master: int | None = None
        self._pty_connected = False
        self._pty_budget = LineBudget(0.0)
        if pty:
            master, slave = os.openpty()
            tty.setraw(slave)
            self.endpoints["pty"] = os.ttyname(slave)
            os.close(slave)  # the path stays openable while the master is open
            os.set_blocking(master, False)
            self._master = master
        self._listener: socket.socket | None = None
        self._client: Rfc2217Session | None = None
        if rfc2217_port is not None:
            listener = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                listener.bind((host, rfc2217_port))
            except BaseException:
                listener.close()
                self.close()
                raise
            listener.listen(LISTEN_BACKLOG)
            listener.setblocking(False)
            self._listener = listener
            bound = listener.getsockname()[1]
            shown = f"[{host}]" if ":" in host else host
            self.endpoints["rfc2217"] = f"rfc2217://{shown}:{bound}"

    def stats(self) -> dict[str, int]:
        """Traffic and what went wrong, by kind (every counter, zeros included)."""
        out = dict.fromkeys(STAT_KEYS, 0)
        out.update(self.counters)
        out["bytes_to_host"] = self.bytes_to_host
        out["bytes_from_host"] = self.bytes_from_host
        return out

    # -- the real-time service ------------------------------------------------------------
    def service(self, now: float) -> None:
        """Exchange everything due by `now` (seconds on the loop's clock)."""
        self._now = now
        self._service_pty_input(now)
        self._service_rfc2217_input(now)
        chunks = self.device.transmit(now)
        self._deliver(chunks, now)
        if self._client is not None:
            self._client.flush()
            if not self._client.alive:
                self._drop_rfc2217_client()

    def _deliver(self, chunks: list[tuple[float, bytes]], now: float) -> None:
        for wire, connected, target in (
            (self._wire_pty, self._pty_connected, self._write_pty),
            (self._wire_rfc, self._client is not None, self._write_rfc2217),
        ):
            if not connected:
                wire.clear()  # a device talking to an unplugged cable: the bytes are lost
                continue
            for t_ready, data in chunks:
                if wire.line_free_at - t_ready > LINE_BACKLOG_S:
                    self.counters["line_overrun_bytes"] += len(data)  # more than the line carries
                    continue
                wire.send(data, t_ready)
            due = wire.receive(now)
            if due:
                target(due)

    def _from_host(self, data: bytes, client_baud: int, now: float) -> None:
        self.bytes_from_host += len(data)
        data = resample(data, client_baud, self.device.baudrate)
        if data:
            self.device.receive(data, now)

    # -- pty --------------------------------------------------------------------------------
    def _service_pty_input(self, now: float) -> None:
        if self._master is None:
            return
        baud = pty_baudrate(self._master) or self.device.baudrate
        self._wire_pty.receiver_baudrate = baud
        wanted = self._pty_budget.take(READ_CHUNK, baud, now)
        if wanted == 0:
            return  # the client's line is still busy with bytes already taken
        try:
            data = os.read(self._master, wanted)
        except BlockingIOError:
            data = b""
            self._set_pty_connected(True)
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self._set_pty_connected(False)  # EIO: no client holds the slave open
            return
        else:
            self._set_pty_connected(True)
        self._pty_budget.refund(wanted - len(data))
        if data:
            self._from_host(data, baud, now)

    def _set_pty_connected(self, connected: bool) -> None:
        if connected and not self._pty_connected:
            self._wire_pty.clear()
            self.counters["pty_clients"] += 1
        self._pty_connected = connected

    def _write_pty(self, data: bytes) -> None:
        if self._master is None:
            return
        self.bytes_to_host += len(data)
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0  # the client stopped reading and the pty is full
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self._pty_connected = False
            return
        if written < len(data):
            self.counters["pty_unsent_bytes"] += len(data) - written  # overrun, as on a UART

    # -- RFC 2217 ---------------------------------------------------------------------------
    def _service_rfc2217_input(self, now: float) -> None:
        if self._listener is None:
            return
        if self._client is None:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.counters["rfc2217_accept_errors"] += 1  # e.g. out of descriptors
                return
            self._wire_rfc.clear()
            self._client = Rfc2217Session(
                sock, self.device.baudrate, self._on_rfc2217_dtr, self.counters, now
            )
            self.counters["rfc2217_clients"] += 1
        client = self._client
        data = client.receive(now)
        if data:
            self._from_host(data, client.lines.baudrate, now)
        self._wire_rfc.receiver_baudrate = client.lines.baudrate

    def _on_rfc2217_dtr(self, level: bool) -> None:
        self.device.set_dtr(level, self._now)

    def _write_rfc2217(self, data: bytes) -> None:
        if self._client is None:
            return
        self.bytes_to_host += len(data)
        self._client.send_data(data)

    def _drop_rfc2217_client(self) -> None:
        """The client has gone: the device sees the lines of a port nobody holds."""
        if self._client is not None:
            client, self._client = self._client, None
            client.close()
            self._wire_rfc.clear()

    def close(self) -> None:
        self._drop_rfc2217_client()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        if self._master is not None:
            os.close(self._master)
            self._master = None

    def __enter__(self) -> SerialEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RealtimeLoop:
    """Call services with the time since start, every `period` seconds on the monotonic clock."""

    def __init__(self, period: float = 0.001) -> None:
        if period <= 0:
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.period = period
        self._services: list[Callable[[float], None]] = []
        self._stopped = False

    def add(self, service: Callable[[float], None]) -> None:
        self._services.append(service)

    def stop(self) -> None:
        """Ask a running loop to return after its current iteration (safe from a signal handler)."""
        self._stopped = True

    def run(self, duration: float | None = None) -> float:
        """Run until `duration` seconds pass, `stop()` is called or Ctrl-C; return elapsed time."""
        start = time.monotonic()
        tick = 0
        now = 0.0
        try:
            while not self._stopped and (duration is None or now < duration):
                now = time.monotonic() - start
                for service in self._services:
                    service(now)
                tick += 1
                delay = start + tick * self.period - time.monotonic()
                if delay > 0:
                    select.select([], [], [], delay)
                else:
                    tick = int((time.monotonic() - start) / self.period) + 1  # fell behind: skip
        except KeyboardInterrupt:
            pass
        return time.monotonic() - start


def write_ports_file(path: str | os.PathLike[str], mapping: dict) -> None:
    """Write the endpoint map as JSON atomically, so a watcher never reads half a file."""
    target = pathlib.Path(path)
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(json.dumps(mapping, indent=2, sort_keys=True) + "\n")
    tmp.replace(target)
