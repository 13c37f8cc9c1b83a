"""`hil://`: pyserial ports to emulated devices in this process, no pty, on any OS.

    serial.serial_for_url("hil://rplidar-a2?room=6x4&seed=1", baudrate=115200, timeout=1)
    serial.serial_for_url("hil://md49?speed=0.2,0.3")
    serial.serial_for_url("hil://rplidar-a2?faults=faults.yaml&fault_log=log.jsonl")

Devices and their options (the text forms of `dcl_hil.testing`'s keyword arguments):

    rplidar-a2   room=WxH  pose=x,y,theta  profile=a2m8|a2m8-legacy  seed=N
    md49         speed=L,R (rim m/s until a host commands the board)  baud=38400|9600 (jumper)
    both         faults=FILE (a schedule, `at` from the first open)  fault_log=FILE  seed=N

The line is paced on the wall clock (`paced.PacedLine`): a byte becomes readable when the line
would have delivered it (looked at in 1 ms frames, as a USB adapter delivers them), a host at
another baud rate than the device reads garbage (and the device hears garbage), DTR reaches the
device (pyserial asserts it on open, which stops an A2's motor: clear it before). The device is
created at the first `open()` and lives as long as the port object: `close()` is a host letting
go of the port (DTR drops; what the device sends is lost until the next `open()`, but it keeps
running, so a lidar left scanning is still scanning). A new `serial_for_url` is a new device. An
`unplug` fault breaks the port as a vanished USB adapter does (`SerialException` on every call)
until it is closed and opened again once the device is back.

Beyond pyserial's API: `inject(kind, duration=None, **params)` and `clear()` at the device's
current time, `fault_log`, `stats()`, `sent` / `wire` (recordings of what the device sent and
what the line carried, with device times) and `device` (the mock).
"""

from __future__ import annotations

import errno
import threading
import time
import urllib.parse
from typing import Any

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, to_bytes

from dcl_hil.errors import ConfigError
from dcl_hil.testing import devices
from dcl_hil.testing.paced import PacedLine
from firmware_mocks.faults import Fault, FaultLog

POLL_S = 0.002  # longest sleep of a blocking read with nothing in flight
USB_FRAME_S = 0.001  # bytes reach the host in 1 ms frames, as from a USB serial adapter
OPTIONS = {
    "rplidar-a2": ("room", "pose", "profile", "seed", "faults", "fault_log"),
    "md49": ("speed", "baud", "seed", "faults", "fault_log"),
}
MD49_STEP_S = 0.004  # the wheels follow the board's commands within this (its ramp ticks 16 ms)


def parse_url(url: str) -> tuple[str, dict[str, str]]:
    """(device, options) of a `hil://` URL; a `SerialException` names the part that is wrong."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme.lower() != "hil":
        raise SerialException(f"expected a hil:// URL, got {url!r}")
    device = parts.netloc.lower()
    if device not in OPTIONS:
        raise SerialException(
            f"{url!r}: unknown device {device!r}; hil:// serves {', '.join(OPTIONS)}"
        )
    if parts.path not in ("", "/") or parts.fragment:
        raise SerialException(
            f"{url!r}: unexpected {parts.path or parts.fragment!r} after the device"
        )
    options: dict[str, str] = {}
    for key, value in urllib.parse.parse_qsl(parts.query, keep_blank_values=True):
        if key not in OPTIONS[device]:
            takes = ", ".join(OPTIONS[device])
            raise SerialException(f"{url!r}: {key!r} is not a {device} option; it takes: {takes}")
        if key in options:
            raise SerialException(f"{url!r}: option {key!r} given twice")
        options[key] = value
    return device, options


def _int(options: dict[str, str], key: str, default: int) -> int:
    text = options.get(key)
    if text is None:
        return default
    try:
        return int(text)
    except ValueError:
        raise ConfigError(key, f"expected an integer, got {text!r}") from None


def build(device: str, options: dict[str, str]) -> tuple[devices.SerialChain, PacedLine, Any]:
    """The device chain of a parsed URL, its line and its fault log."""
    seed = _int(options, "seed", 0)
    log = FaultLog(options["fault_log"]) if options.get("fault_log") else FaultLog()
    if device == "rplidar-a2":
        mock = devices.rplidar(
            options.get("room", "6x4"), options.get("pose"), options.get("profile", "a2m8"), seed
        )
        chain = devices.SerialChain.of(mock, "lidar", options.get("faults"), seed=seed, log=log)
        line = PacedLine(chain.wire)
    else:
        wheels = devices.wheels_of(options.get("speed", "0,0"))
        board = devices.md49(wheels, _int(options, "baud", 38400))
        chain = devices.SerialChain.of(board, "md49", options.get("faults"), seed=seed, log=log)
        line = PacedLine(chain.wire, step=MD49_STEP_S, tick=devices.follow_commands(board, wheels))
    return chain, line, log


class Serial(SerialBase):
    """A pyserial port to an emulated device (see the module docstring)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._chain: devices.SerialChain | None = None
        self._line: PacedLine | None = None
        self._log: FaultLog | None = None
        self._built_for: str | None = None
        self._t0 = 0.0
        self._opened_at = 0.0
        self._lock = threading.RLock()
        self._cancel = threading.Event()
        super().__init__(*args, **kwargs)

    # -- pyserial's port life cycle -------------------------------------------------------------
    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        with self._lock:
            if self._built_for != self._port:
                self._create(self._port)
            line = self._line
            assert line is not None
            line.advance(self._now())
            if not self._present():
                raise SerialException(
                    errno.ENOENT, f"could not open port {self._port}: the device is unplugged"
                )
            self._opened_at = line.now
            line.connected = True
            self.is_open = True
            self._reconfigure_port()
            if not self._dsrdtr:
                self._update_dtr_state()
            self.reset_input_buffer()
            self.reset_output_buffer()

    def _create(self, url: str) -> None:
        device, options = parse_url(url)
        try:
            chain, line, log = build(device, options)
        except (ConfigError, OSError) as exc:
            raise SerialException(f"{url!r}: {exc}") from None
        if self._log is not None:
            self._log.close()
        self._chain, self._line, self._log = chain, line, log
        line.set_baudrate(self._baudrate, 0.0)
        self._built_for = url
        self._t0 = time.monotonic()

    def close(self) -> None:
        """Let go of the port: DTR drops (as a tty's HUPCL does); the device keeps running."""
        with self._lock:
            if self.is_open and self._line is not None:
                self._line.set_dtr(False, self._now())
                self._line.disconnect()
            self.is_open = False
        self._cancel.set()

    def __del__(self) -> None:
        if getattr(self, "_log", None) is not None:
            self._log.close()

    def _reconfigure_port(self, force_update: bool = False) -> None:
        if not isinstance(self._baudrate, int) or not 0 < self._baudrate < 2**32:
            raise ValueError(f"invalid baudrate: {self._baudrate!r}")
        if self._line is not None and self.is_open:
            with self._lock:
                self._line.set_baudrate(self._baudrate, self._now())

    # -- data -----------------------------------------------------------------------------------
    @property
    def in_waiting(self) -> int:
        with self._lock:
            return self._sync().in_waiting

    @property
    def out_waiting(self) -> int:
        with self._lock:
            return self._sync().out_waiting

    def read(self, size: int = 1) -> bytes:
        """Up to `size` bytes within `timeout` (None: wait for all; 0: what has arrived)."""
        start = time.monotonic()
        deadline = None if self._timeout is None else start + self._timeout
        gap = self._inter_byte_timeout
        out = bytearray()
        last_byte = start
        self._cancel.clear()
        while True:
            with self._lock:
                line = self._sync()
                got = line.read(size - len(out))
                nxt = line.next_arrival()
                per_byte = 10.0 / line.baudrate
                dev_now = line.now
            now = time.monotonic()
            if got:
                out += got
                last_byte = now
            if len(out) >= size or self._timeout == 0:
                break
            if deadline is not None and now >= deadline:
                break
            if gap is not None and out and now - last_byte >= gap:
                break
            # nothing in flight: look again soon; else sleep until the bytes wanted can be in
            wait = POLL_S if nxt is None else max(nxt - dev_now, (size - len(out)) * per_byte)
            if gap is not None:
                wait = min(wait, gap)
            if deadline is not None:
                wait = min(wait, deadline - now)
            if self._cancel.wait(max(wait, 0.0)):
                break
        return bytes(out)

    def write(self, data: Any) -> int:
        data = to_bytes(data)
        with self._lock:
            line = self._sync()
            line.write(data, self._now())
        return len(data)

    def flush(self) -> None:
        """Wait until every byte written has reached the device."""
        with self._lock:
            line = self._sync()
            wait = line.drained_at() - line.now
        if wait > 0:
            time.sleep(wait)

    def reset_input_buffer(self) -> None:
        with self._lock:
            self._sync().reset_input()

    def reset_output_buffer(self) -> None:
        with self._lock:
            self._sync().reset_output()

    def cancel_read(self) -> None:
        self._cancel.set()

    # -- modem lines: DTR reaches the device; the A2 and MD49 adapters wire no input lines ------
    def _update_dtr_state(self) -> None:
        if self.is_open and self._line is not None:
            with self._lock:
                self._sync().set_dtr(bool(self._dtr_state), self._now())

    def _update_rts_state(self) -> None:
        """RTS is not wired to either device."""

    def _update_break_state(self) -> None:
        """A break is not modelled: the devices ignore it."""

    @property
    def cts(self) -> bool:
        self._sync()
        return False

    @property
    def dsr(self) -> bool:
        self._sync()
        return False

    @property
    def ri(self) -> bool:
        self._sync()
        return False

    @property
    def cd(self) -> bool:
        self._sync()
        return False

    # -- the test kit's face --------------------------------------------------------------------
    @property
    def device(self) -> Any:
        """The mock (take `lock` to look at its state while another thread uses the port)."""
        return self._built().mock

    @property
    def lock(self) -> threading.RLock:
        return self._lock

    @property
    def sent(self) -> Any:
        """What the device put on its UART: `.chunks()` of (device time, bytes), `.data()`."""
        return self._built().sent

    @property
    def wire(self) -> Any:
        """What the line carried (faults applied), like `sent`."""
        return self._built().wire

    def device_time(self) -> float:
        """Seconds since the device was created (the clock of `sent`, `wire` and `fault_log`)."""
        return self._now()

    def inject(self, kind: str, duration: float | None = None, **params: Any) -> Fault:
        """Start a fault now (checked like a schedule entry)."""
        with self._lock:
            chain = self._built()
            self._line.advance(self._now())  # type: ignore[union-attr]
            return chain.faults.inject(kind, self._line.now, duration, **params)  # type: ignore[union-attr]

    def clear(self) -> None:
        """End every fault in progress now."""
        with self._lock:
            chain = self._built()
            self._line.advance(self._now())  # type: ignore[union-attr]
            chain.faults.clear(self._line.now)  # type: ignore[union-attr]

    @property
    def fault_log(self) -> list[dict[str, Any]]:
        return self._built().faults.fault_log

    def stats(self) -> dict[str, int]:
        """The line's counters and the fault layer's."""
        with self._lock:
            return {**self._line.stats(), **self._built().faults.stats()}  # type: ignore[union-attr]

    # -- internals ------------------------------------------------------------------------------
    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _built(self) -> devices.SerialChain:
        if self._chain is None:
            raise PortNotOpenError()
        return self._chain

    def _present(self) -> bool:
        return bool(getattr(self._built().faults, "present", True))

    def _sync(self) -> PacedLine:
        """The line brought up to now; a closed or unplugged port raises as pyserial's do."""
        if not self.is_open or self._line is None:
            raise PortNotOpenError()
        now = self._now()
        if now - self._line.now >= USB_FRAME_S:
            self._line.advance(now)
        if any(
            e["kind"] == "unplug" and e["phase"] == "start" and e["t"] >= self._opened_at
            for e in self._built().faults.fault_log
        ):
            raise SerialException(
                errno.EIO, f"{self._port}: the device was unplugged; close and reopen the port"
            )
        return self._line
