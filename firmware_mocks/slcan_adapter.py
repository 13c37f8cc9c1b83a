"""A Lawicel SLCAN USB-CAN adapter on a pty, so an unmodified python-can `slcan` client (any
process) talks to an emulated CAN bus.

The adapter owns the pty master; clients open `adapter.path` (`can.Bus(interface="slcan",
channel=adapter.path, bitrate=500000, sleep_after_open=0)`). ASCII commands end in `\\r` and are
answered `\\r` (OK) or `\\a` (error): `C` close, `O` open, `L` listen-only, `S0`–`S8` bitrate
(only while closed), `V` → `V1013`, `N` → `NEMU1`, `F` → `F00`, and the empty line python-can sends
for the FD data rate. Host frames `t`/`T`/`r`/`R` are acknowledged `z`/`Z` and returned by
`service()` for the emulated bus; frames from the bus (`deliver`) go out as
`t<id:3><dlc><data>\\r` / `T<id:8>…` while the channel is open. Anything else is an error (`\\a`)
and counted; a line longer than any command (`MAX_LINE`) is not buffered, only counted. A client
at another bitrate than the emulated bus sees no frames, as on a real bus.

No threads: the caller runs `service(now)` from a real-time loop.

`link=PATH` keeps a symlink to the pty at PATH (as `socat` does with `link=`), so a client can be
configured with a fixed device path; it is removed on `close` (if it still points here). An
existing symlink at PATH is replaced (a stale one from a killed run); anything else there is
refused (`FileExistsError`).
"""

from __future__ import annotations

import errno
import os
import pathlib
import tty

import can

BITRATES = {
    "S0": 10_000,
    "S1": 20_000,
    "S2": 50_000,
    "S3": 100_000,
    "S4": 125_000,
    "S5": 250_000,
    "S6": 500_000,
    "S7": 800_000,
    "S8": 1_000_000,
}
OK, ERROR = b"\r", b"\a"
MAX_LINE = 64  # characters; the longest SLCAN command (`T` + 8 id + dlc + 16 data) has 26


def replace_symlink(link: pathlib.Path, target: str) -> None:
    """Point `link` at `target` atomically (a client never sees it missing or half made)."""
    tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(target)
    tmp.replace(link)


def frame_line(msg: can.Message) -> bytes:
    """The SLCAN text of one classic frame."""
    if msg.is_extended_id:
        head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc}"
    else:
        head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc}"
    body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return (head + body).encode() + OK


def parse_frame(line: str) -> can.Message:
    """A host `t`/`T`/`r`/`R` line (without `\\r`) as a Message; ValueError if malformed."""
    extended = line[0] in "TR"
    id_len = 8 if extended else 3
    arbitration_id = int(line[1 : 1 + id_len], 16)
    dlc = int(line[1 + id_len])
    remote = line[0] in "rR"
    data = b"" if remote else bytes.fromhex(line[2 + id_len : 2 + id_len + 2 * dlc])
    if dlc > 8 or (not remote and len(data) != dlc):
        raise ValueError(f"bad SLCAN frame {line!r}")
    return can.Message(
        arbitration_id=arbitration_id,
        is_extended_id=extended,
        is_remote_frame=remote,
        dlc=dlc,
        data=data,
    )


class SlcanAdapter:
    """The adapter (see module docstring). `bus_bitrate` is the emulated bus's bit rate."""

    def __init__(
        self, *, bus_bitrate: int = 500_000, link: str | os.PathLike[str] | None = None
    ) -> None:
        self.link = None if link is None else pathlib.Path(link)
        if self.link is not None and self.link.exists() and not self.link.is_symlink():
            raise FileExistsError(f"{self.link} exists and is not a symlink: not replacing it")
        master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)  # the path stays openable while the master is open
        os.set_blocking(master, False)
        self._master: int | None = master
        if self.link is not None:
            replace_symlink(self.link, self.path)
        self.bus_bitrate = bus_bitrate
        self.bitrate: int | None = None
        self.is_open = False
        self.listen_only = False
        self._line = bytearray()
        self._overlong = False
        self.errors = 0
        self.overlong_lines = 0
        self.delivered = 0
        self.undelivered = 0

    def service(self, now: float) -> list[can.Message]:
        """Answer the client's commands; return the frames it transmitted (timestamped `now`)."""
        if self._master is None:
            return []
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return []
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self._client_gone()
            return []
        frames: list[can.Message] = []
        reply = bytearray()
        for byte in data:
            if byte != OK[0]:
                if len(self._line) < MAX_LINE:
                    self._line.append(byte)
                else:
                    self._overlong = True
                continue
            if self._overlong:
                self._overlong = False
                self.overlong_lines += 1
                answer, frame = self._error()
            else:
                answer, frame = self._command(self._line.decode("ascii", "replace"))
            self._line.clear()
            reply += answer
            if frame is not None:
                frame.timestamp = now
                frames.append(frame)
        if reply:
            self._write(bytes(reply))
        return frames

    def deliver(self, msg: can.Message) -> bool:
        """Put a frame from the emulated bus on the line; False if the client cannot get it."""
        if not self.is_open or self.bitrate != self.bus_bitrate or msg.is_error_frame:
            self.undelivered += 1
            return False
        self.delivered += 1
        return self._write(frame_line(msg))

    def stats(self) -> dict[str, int]:
        """Frames delivered or not, and what the client sent wrong."""
        return {
            "delivered": self.delivered,
            "undelivered": self.undelivered,
            "errors": self.errors,
            "overlong_lines": self.overlong_lines,
        }

    def close(self) -> None:
        if self._master is not None:
            os.close(self._master)
            self._master = None
        if self.link is not None and self.link.is_symlink() and os.readlink(self.link) == self.path:
            self.link.unlink()  # unless another run has taken it over

    def __enter__(self) -> SlcanAdapter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ------------------------------------------------------------------------------
    def _command(self, line: str) -> tuple[bytes, can.Message | None]:
        if line == "":
            return OK, None
        head = line[0]
        if head in "tTrR":
            if not self.is_open or self.listen_only:
                return self._error()
            try:
                frame = parse_frame(line)
            except (ValueError, IndexError):
                return self._error()
            return (b"Z" if frame.is_extended_id else b"z") + OK, frame
        if line in BITRATES and not self.is_open:
            self.bitrate = BITRATES[line]
            return OK, None
        if line in ("O", "L") and not self.is_open and self.bitrate is not None:
            self.is_open, self.listen_only = True, line == "L"
            return OK, None
        if line in ("O", "L") and self.is_open:
            return OK, None  # python-can sends O twice; already open is not an error
        if line == "C":
            self.is_open = False
            return OK, None
        if line == "V":
            return b"V1013" + OK, None
        if line == "N":
            return b"NEMU1" + OK, None
        if line == "F":
            return b"F00" + OK, None
        return self._error()

    def _error(self) -> tuple[bytes, None]:
        self.errors += 1
        return ERROR, None

    def _write(self, data: bytes) -> bool:
        if self._master is None:
            return False
        try:
            os.write(self._master, data)
        except BlockingIOError:
            return False  # the client stopped reading: overrun
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self._client_gone()
            return False
        return True

    def _client_gone(self) -> None:
        """EIO: no client holds the slave open; the next client starts a closed channel."""
        self.is_open = False
        self._line.clear()
        self._overlong = False
