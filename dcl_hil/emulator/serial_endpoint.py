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

Faults (a device wrapped in `firmware_mocks.faults.FaultySerial`):
- `unplug`: while the device's `present` is False the endpoint is gone as a USB adapter is: the
  pty master is closed (its /dev/pts path vanishes, a client holding it reads EIO), the RFC 2217
  client is dropped and the listener closed (new clients are refused). When the device is back, a
  new pty (a new path) and the same TCP port. `link` keeps a stable symlink to the current pty (as
  `socat`'s `link=` and udev's /dev/serial/by-id do): removed while unplugged, recreated on return.
- `keep_streaming`: the A2 never knows a host has gone and keeps scanning. Without the fault, what
  it streams while no host holds the port is lost (a closed port's adapter drops it). While the
  device's `keep_streaming` is set, that output stays in the port's buffer, bounded like an OS
  tty buffer (`STALE_BUFFER`, the oldest kept, the rest counted), and the next host to open the
  port reads these stale bytes first, before any reply to what it sends (they drain at the line
  rate from the moment it opens, so pyserial's flush on open does not catch them).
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
from firmware_mocks.faults import FaultySerial

# struct termios2 { tcflag_t c_iflag, c_oflag, c_cflag, c_lflag; cc_t c_line; cc_t c_cc[19];
#                   speed_t c_ispeed, c_ospeed; }  -- 44 bytes on Linux.
_TERMIOS2 = struct.Struct("4I B 19s 2I")
_TCGETS2 = (2 << 30) | (_TERMIOS2.size << 16) | (ord("T") << 8) | 0x2A
LISTEN_BACKLOG = 64  # clients waiting for a busy port (beyond it, their SYNs are retried)
STALE_BUFFER = 4096  # bytes a port nobody holds keeps for its next host (keep_streaming)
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
    "unplugged",  # times the device vanished (pty closed, listener closed)
    "replugged",  # times it came back (new pty, same TCP port)
    "rfc2217_clients_unplugged",  # sessions dropped because the device vanished
    "rfc2217_relisten_errors",  # the TCP port could not be bound again on return (retried)
    "stale_bytes",  # kept while no host held the port (keep_streaming), read by the next host
    "stale_lost_bytes",  # beyond STALE_BUFFER, or gone with an unplug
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
        link: str | os.PathLike[str] | None = None,
    ) -> None:
        self.device = device
        self._now = 0.0
        self._wire_pty = TimedWire(device.baudrate)
        self._wire_rfc = TimedWire(device.baudrate)
        self.bytes_to_host = 0
        self.bytes_from_host = 0
        self.counters: collections.Counter[str] = collections.Counter()
        self.endpoints: dict[str, str] = {}
        self.link = None if link is None else pathlib.Path(link)
        if self.link is not None and self.link.exists() and not self.link.is_symlink():
            raise FileExistsError(errno.EEXIST, "exists and is not a symlink", str(self.link))
        self._pty = pty
        self._master: int | None = None
        self._pty_connected = False
        self._pty_budget = LineBudget(0.0)
        self._present = True
        self._stale = bytearray()
        self._host = host
        self._listener: socket.socket | None = None
        self._client: Rfc2217Session | None = None
        self._rfc_port = rfc2217_port
        try:
            self._open_pty()
            if rfc2217_port is not None:
                self._listen()
        except BaseException:
            self.close()
            raise
        if self._listener is not None:
            self._rfc_port = self._listener.getsockname()[1]  # the same port after an unplug
            shown = f"[{host}]" if ":" in host else host
            self.endpoints["rfc2217"] = f"rfc2217://{shown}:{self._rfc_port}"

    def _open_pty(self) -> None:
        if not self._pty:
            return
        master, slave = os.openpty()
        tty.setraw(slave)
        self.endpoints["pty"] = os.ttyname(slave)
        os.close(slave)  # the path stays openable while the master is open
        os.set_blocking(master, False)
        self._master = master
        self._pty_connected = False
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
            tmp.unlink(missing_ok=True)
            os.symlink(self.endpoints["pty"], tmp)
            if self.link.exists() and not self.link.is_symlink():
                tmp.unlink()
                raise FileExistsError(errno.EEXIST, "exists and is not a symlink", str(self.link))
            os.replace(tmp, self.link)  # atomic: a client never finds a half-made link

    def _close_pty(self) -> None:
        link = self.link
        if (
            link is not None
            and link.is_symlink()
            and os.readlink(link) == self.endpoints.get("pty")
        ):
            link.unlink()  # ours (not one a newer server made)
        if self._master is not None:
            os.close(self._master)
            self._master = None
        self._pty_connected = False

    def _listen(self) -> None:
        host = self._host
        listener = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((host, self._rfc_port))
        except BaseException:
            listener.close()
            raise
        listener.listen(LISTEN_BACKLOG)
        listener.setblocking(False)
        self._listener = listener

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
        present = bool(getattr(self.device, "present", True))
        if present != self._present:
            (self._replug if present else self._unplug)()
        elif present and self._rfc_port is not None and self._listener is None:
            self._replug_listener()

    # -- unplug ---------------------------------------------------------------------------
    def _unplug(self) -> None:
        """The device has vanished: no pty, no RFC 2217 client, nobody accepted."""
        self._present = False
        self.counters["unplugged"] += 1
        if self._client is not None:
            self.counters["rfc2217_clients_unplugged"] += 1
        self._drop_rfc2217_client()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        self._close_pty()
        self.endpoints.pop("pty", None)
        self.counters["stale_lost_bytes"] += len(self._stale)
        self._stale.clear()

    def _replug(self) -> None:
        """It is back: a new pty (and link), the same TCP port."""
        self._present = True
        self.counters["replugged"] += 1
        self._open_pty()
        if self._rfc_port is not None:
            self._replug_listener()

    def _replug_listener(self) -> None:
        try:
            self._listen()
        except OSError:
            self.counters["rfc2217_relisten_errors"] += 1  # taken meanwhile: retried next service

    def _deliver(self, chunks: list[tuple[float, bytes]], now: float) -> None:
        nobody = not (self._pty_connected or self._client is not None)
        if chunks and nobody and getattr(self.device, "keep_streaming", False):
            self._keep_stale(chunks)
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

    def _keep_stale(self, chunks: list[tuple[float, bytes]]) -> None:
        """What the device streams while nobody holds the port, up to STALE_BUFFER."""
        for _, data in chunks:
            room = STALE_BUFFER - len(self._stale)
            self._stale += data[:room]
            self.counters["stale_lost_bytes"] += max(len(data) - room, 0)

    def _hand_stale(self, wire: TimedWire) -> None:
        """A host opened the port: the stale bytes come first, at the line rate (the adapter's
        buffer drains once the host polls it, after pyserial's flush on open)."""
        if self._stale:
            data, self._stale = bytes(self._stale), bytearray()
            self.counters["stale_bytes"] += len(data)
            wire.send(data, self._now)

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
        was = self._pty_connected
        self._pty_connected = connected
        if connected and not was:
            self._wire_pty.clear()
            self.counters["pty_clients"] += 1
            self._hand_stale(self._wire_pty)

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
            self._hand_stale(self._wire_rfc)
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
        self._close_pty()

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


def with_fault_stats(stats: dict[str, int], device: object) -> dict[str, int]:
    """An endpoint's counters and, for a device behind `FaultySerial`, its fault counters
    (`fault_corrupted_bytes`, ...)."""
    faults = device.stats() if isinstance(device, FaultySerial) else {}
    return {**stats, **{f"fault_{k}": v for k, v in faults.items()}}


def write_ports_file(path: str | os.PathLike[str], mapping: dict) -> None:
    """Write the endpoint map as JSON atomically, so a watcher never reads half a file."""
    target = pathlib.Path(path)
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(json.dumps(mapping, indent=2, sort_keys=True) + "\n")
    tmp.replace(target)
