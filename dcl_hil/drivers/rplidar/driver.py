"""RPLIDAR A2 driver: the sans-I/O `protocol` over any pyserial-like port.

`RPLidar("/dev/ttyUSB0")`, `RPLidar("rfc2217://127.0.0.1:40123")`, `RPLidar("socket://…")`,
`RPLidar("loop://")` open the port with `serial.serial_for_url`; an already open port object
(a `serial.Serial`, or `dcl_hil.transport.WirePort` in lockstep) is used as it is. Only `read`,
`write`, `in_waiting`, `timeout`, `dtr` and `close` are used.

Blocking calls (queries, `start_scan`, `iter_scans`, `stop`, `reset`) wait with short reads; on a
`WirePort` those reads advance the simulated clock, so the same code runs in lockstep. `poll()`
never waits: it decodes what has arrived and returns finished scans, which is what a lockstep
node calls after each simulation step.

Recovery: a fault that ends a scan surfaces as a typed error from `iter_scans` (`DeviceTimeout`
when the data stops: a stalled motor, a reboot, a stalled line; `PortLost` when the port fails:
unplugged). `recover()` then gets the scan going again: it reopens a port the driver opened
(waiting for the path to come back, as /dev/ttyUSB0 does), RESETs the core, restarts the motor
and the same scan mode; a lasting Protection Stop raises `DeviceHealthError` from it.

Timestamps: `clock()` is called after every read and stamps its last byte (earlier bytes are
dated back at the line rate). Default: `port.last_arrival_time` if the port has it (lockstep),
else `time.monotonic`.

Lockstep use (one thread, simulated time)::

    port = WirePort(rx, tx, clock, on_dtr=mock.set_dtr)
    lidar = RPLidar(port)                  # stamps bytes with port.last_arrival_time()
    mode = lidar.scan_modes()[3]           # blocking queries advance the SimClock a few ms
    lidar.start_scan(mode, check_health=False, wait=False)   # only writes the request
    while running:                         # after each simulation step:
        for scan in lidar.poll(): ...      # never waits, never advances the clock
"""

from __future__ import annotations

import contextlib
import errno
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

import serial

from dcl_hil.drivers.rplidar import protocol as P
from dcl_hil.drivers.rplidar.errors import (
    DeviceHealthError,
    DeviceProtocolError,
    DeviceTimeout,
    LocalProtocolError,
    NoValidData,
    PortLost,
    RplidarError,
)
from dcl_hil.samples import Scan

_POLL_S = 0.02  # read granularity of blocking calls
_BANNER_MAX = 4096  # bytes of the boot banner kept by `reset()`
_CONF_FW = 0x0118  # firmware 1.24: GET_LIDAR_CONF and ultra modes (§3.1)
_CHECK = "check the port, the baud rate ({baud}; an A2M8 uses 115200), power and the USB cable"


class RPLidar:
    """An RPLIDAR A2 (or its emulator) on a serial port.

    Parameters:
      port          URL/device path for `serial.serial_for_url`, or an open port object
      baudrate      line rate for a URL (ignored for an open port object)
      timeout       seconds to wait for a reply to a query
      clock         timestamp source for received bytes (see module docstring)
      motor_pwm     PWM used by `start_motor()` (660 ≈ 10 Hz)
      data_timeout  seconds `iter_scans` waits for scan data (covers motor spin-up)
    """

    def __init__(
        self,
        port: str | Any,
        baudrate: int = 115200,
        *,
        timeout: float = 1.0,
        clock: Callable[[], float] | None = None,
        motor_pwm: int = P.DEFAULT_MOTOR_PWM,
        data_timeout: float = 3.0,
    ) -> None:
        self._owns_port = isinstance(port, str)
        self._url = port if isinstance(port, str) else None
        if self._url is not None:
            port = _open(self._url, baudrate)
        self.port = port
        if getattr(port, "timeout", None) != _POLL_S:
            port.timeout = _POLL_S  # set once: pyserial reconfigures the port on every change
        self.baudrate = int(getattr(port, "baudrate", baudrate) or baudrate)
        self.timeout = timeout
        self.data_timeout = data_timeout
        self.motor_pwm = motor_pwm
        if clock is None:
            clock = getattr(port, "last_arrival_time", None) or time.monotonic
        self.clock = clock
        sim = getattr(port, "clock", None)
        self._now: Callable[[], float] = (lambda: sim.now) if sim is not None else time.monotonic
        self.decoder = P.Decoder(byte_time=10.0 / self.baudrate)
        self._assembler: P.ScanAssembler | None = None
        self._info: P.DeviceInfo | None = None
        self._modes: list[P.ScanMode] | None = None
        self.scan_mode: P.ScanMode | None = None
        self._last_mode: P.ScanMode | None = None  # what `recover` restarts
        self._descriptor_pending = False
        self.motor_running = False
        self._set_dtr(False)  # A1 adapters and the SDK fallback: DTR cleared lets the motor spin

    # -- low level --------------------------------------------------------------------------
    def _set_dtr(self, level: bool) -> None:
        """Set DTR where the port has modem lines; a pty rejects it (errno 25), which is fine."""
        try:
            self.port.dtr = level
        except OSError as exc:
            if exc.errno not in (errno.ENOTTY, errno.EINVAL):
                raise
        except (AttributeError, serial.SerialException):
            pass

    def _send(self, frame: bytes) -> None:
        if frame[1] in P.ANSWERED or frame[1] in (P.Command.STOP, P.Command.RESET):
            self.decoder.reset()
        self.port.write(frame)

    def _read(self, block: bool) -> list[P.Event]:
        """Decode what has arrived; if `block`, wait up to one poll interval for a byte."""
        try:
            n = self.port.in_waiting
            if n == 0 and not block:
                return []
            data = self.port.read(max(n, 1))
        except (serial.SerialException, OSError) as exc:
            raise PortLost(
                f"{self._name} failed: {exc}; check the USB cable and power, then recover()"
            ) from exc
        if not data:
            return []
        return self.decoder.feed(data, self.clock())

    def _query(self, frame: bytes, answer: int, what: str) -> P.Response:
        if self._assembler is not None:
            self.stop()
        self._send(frame)
        fed, rejected = self.decoder.bytes_fed, Counter(self.decoder.rejected)
        deadline = self._now() + self.timeout
        others: list[str] = []  # replies of another kind, as they arrived
        while True:
            for ev in self._read(block=True):
                if isinstance(ev, P.Response) and ev.data_type == answer:
                    if ev.value is None:
                        raise DeviceProtocolError(
                            f"{what} reply of {len(ev.data)} bytes is malformed: {ev.data!r}"
                        )
                    return ev
                if (
                    len(others) < 3
                    and isinstance(ev, P.Descriptor)
                    and (ev.data_type != answer or ev.send_mode != P.SEND_MODE_SINGLE)
                ):
                    others.append(_describe(ev))
            if self._now() >= deadline:
                break
        want = f"a {_kind(answer)} reply (type 0x{answer:02X})"
        if others:
            raise DeviceProtocolError(
                f"{what} on {self._name} was answered with {', then '.join(others)} instead "
                f"of {want}: is this an RPLIDAR A2, and is another program using the port?"
            )
        seen = _seen(self.decoder.bytes_fed - fed, self.decoder.rejected - rejected)
        raise DeviceTimeout(
            f"no {what} reply within {self.timeout} s on {self._name} ({seen}): "
            + _CHECK.format(baud=self.baudrate)
        )

    @property
    def _name(self) -> str:
        return repr(getattr(self.port, "name", None) or getattr(self.port, "port", self.port))

    @property
    def rejected(self) -> Counter[str]:
        """Bytes the decoder rejected, by reason."""
        return self.decoder.rejected

    # -- queries ----------------------------------------------------------------------------
    def info(self) -> P.DeviceInfo:
        rsp = self._query(P.encode_request(P.Command.GET_INFO), P.AnswerType.DEVINFO, "GET_INFO")
        self._info = rsp.value
        return self._info

    def health(self) -> P.Health:
        frame = P.encode_request(P.Command.GET_HEALTH)
        return self._query(frame, P.AnswerType.DEVHEALTH, "GET_HEALTH").value

    def sample_rate(self) -> P.SampleRate:
        frame = P.encode_request(P.Command.GET_SAMPLERATE)
        return self._query(frame, P.AnswerType.SAMPLE_RATE, "GET_SAMPLERATE").value

    def acc_board_flags(self) -> int:
        """Accessory-board support flags; bit 0 = motor PWM control."""
        frame = P.encode_acc_board_flag()
        return self._query(frame, P.AnswerType.ACC_BOARD_FLAG, "GET_ACC_BOARD_FLAG").value

    def conf(self, conf_type: int, mode_id: int | None = None) -> P.ConfReply:
        frame = P.encode_lidar_conf(conf_type, mode_id)
        reply = self._query(frame, P.AnswerType.LIDAR_CONF, f"GET_LIDAR_CONF 0x{conf_type:02X}")
        if reply.value.conf_type != conf_type:
            raise DeviceProtocolError(
                f"GET_LIDAR_CONF 0x{conf_type:02X} answered for type 0x{reply.value.conf_type:X}"
            )
        return reply.value

    @property
    def conf_supported(self) -> bool:
        """Firmware ≥ 1.24 answers GET_LIDAR_CONF and has the ultra-capsule modes."""
        info = self._info or self.info()
        return info.firmware_version >= _CONF_FW

    def scan_modes(self) -> list[P.ScanMode]:
        """Every scan mode, enumerated from the device (legacy firmware: Standard, Express)."""
        if self._modes is None:
            if self.conf_supported:
                self._modes = [self._mode(i) for i in range(self._count())]
            else:
                rate = self.sample_rate()
                self._modes = [
                    P.ScanMode(0, "Standard", rate.t_standard_us, 16.0, P.AnswerType.MEASUREMENT),
                    P.ScanMode(1, "Express", rate.t_express_us, 16.0, P.AnswerType.CAPSULED),
                ]
        return list(self._modes)

    def _count(self) -> int:
        return self.conf(P.ConfType.SCAN_MODE_COUNT).as_int()

    def _mode(self, mode_id: int) -> P.ScanMode:
        us = self.conf(P.ConfType.SCAN_MODE_US_PER_SAMPLE, mode_id).as_int() / 256.0
        dist = self.conf(P.ConfType.SCAN_MODE_MAX_DISTANCE, mode_id).as_int() / 256.0
        ans = self.conf(P.ConfType.SCAN_MODE_ANS_TYPE, mode_id).as_int()
        name = self.conf(P.ConfType.SCAN_MODE_NAME, mode_id).as_name()
        return P.ScanMode(mode_id, name, us, dist, ans)

    def typical_mode(self) -> P.ScanMode:
        modes = self.scan_modes()
        if not self.conf_supported:
            return modes[1]
        wanted = self.conf(P.ConfType.SCAN_MODE_TYPICAL).as_int()
        return self._resolve(wanted)

    def _resolve(self, mode: str | int | None) -> P.ScanMode:
        if mode is None:
            return self.typical_mode()
        modes = self.scan_modes()
        for m in modes:
            if (isinstance(mode, int) and m.id == mode) or (
                isinstance(mode, str) and m.name.lower() == mode.lower()
            ):
                return m
        names = ", ".join(f"{m.id}={m.name}" for m in modes)
        raise LocalProtocolError(f"scan mode {mode!r} is not offered by this device ({names})")

    # -- motor ------------------------------------------------------------------------------
    def set_pwm(self, pwm: int) -> None:
        self.port.write(P.encode_motor_pwm(pwm))
        self.motor_running = pwm > 0

    def start_motor(self, pwm: int | None = None) -> None:
        self._set_dtr(False)
        self.set_pwm(self.motor_pwm if pwm is None else pwm)

    def stop_motor(self) -> None:
        self.set_pwm(0)
        self._set_dtr(True)

    # -- scanning ---------------------------------------------------------------------------
    def start_scan(
        self,
        mode: str | int | P.ScanMode | None = None,
        *,
        force: bool = False,
        check_health: bool = True,
        wait: bool = True,
    ) -> P.ScanMode:
        """Start scanning in a mode (name, id, `ScanMode`, or None = typical); return the mode.

        Checks health first: Protection Stop raises `DeviceHealthError` (call `reset()`).
        `wait=False` only writes the request (the descriptor is checked by `poll`); with a
        `ScanMode` and `check_health=False` nothing blocks, as a lockstep node needs once
        `info()` is known.
        """
        chosen = mode if isinstance(mode, P.ScanMode) else self._resolve(mode)
        if check_health:
            h = self.health()
            if h.status == 2:
                raise DeviceHealthError(
                    h.status,
                    h.error_code,
                    f"device in Protection Stop (health Error, code 0x{h.error_code:04X}): "
                    "check the motor and power, then reset()",
                )
        if not self.motor_running:
            self.start_motor()
        if chosen.answer_type == P.AnswerType.MEASUREMENT:
            frame = P.encode_request(P.Command.FORCE_SCAN if force else P.Command.SCAN)
        else:
            frame = P.encode_express_scan(chosen.id if self.conf_supported else 0)
        self._send(frame)
        self.scan_mode = self._last_mode = chosen
        self._assembler = P.ScanAssembler(chosen.name)
        self._descriptor_pending = True
        if not wait:
            return chosen
        deadline = self._now() + self.timeout
        while self._descriptor_pending:
            self._scans(self._read(block=True))
            if self._descriptor_pending and self._now() >= deadline:
                self._assembler = None
                self.scan_mode = None
                raise DeviceTimeout(
                    f"no descriptor for the {chosen.name} scan within {self.timeout} s on "
                    f"{self._name}: check health (Protection Stop ignores scans) and "
                    + _CHECK.format(baud=self.baudrate)
                )
        return chosen

    def _scans(self, events: list[P.Event]) -> list[Scan]:
        out: list[Scan] = []
        assert self._assembler is not None and self.scan_mode is not None
        for ev in events:
            if isinstance(ev, P.Nodes):
                out.extend(self._assembler.push(ev))
            elif isinstance(ev, P.Descriptor) and self._descriptor_pending:
                want = self.scan_mode.answer_type
                if ev.data_type != want or ev.send_mode != P.SEND_MODE_MULTI:
                    raise DeviceProtocolError(
                        f"{self.scan_mode.name} scan answered with type 0x{ev.data_type:02X} "
                        f"mode {ev.send_mode}, expected a 0x{want:02X} stream"
                    )
                self._descriptor_pending = False
        return out

    def poll(self) -> list[Scan]:
        """Scans completed by the bytes that have arrived; never waits, never advances a clock."""
        if self._assembler is None:
            raise LocalProtocolError("poll() before start_scan()")
        return self._scans(self._read(block=False))

    def iter_scans(self, max_scans: int | None = None) -> Iterator[Scan]:
        """Yield full revolutions as they complete (blocking); `max_scans` ends the iteration.

        Raises `DeviceTimeout` if no byte arrives for `data_timeout` seconds, and its subclass
        `NoValidData` if bytes arrive but none of them decodes for that long.
        """
        if self._assembler is None:
            self.start_scan()
        count = 0
        dec = self.decoder
        last_byte = last_valid = self._now()
        fed, rejected = dec.bytes_fed, Counter(dec.rejected)
        while max_scans is None or count < max_scans:
            before, decoded = dec.bytes_fed, dec.bytes_decoded
            for scan in self._scans(self._read(block=True)):
                yield scan
                count += 1
                if max_scans is not None and count >= max_scans:
                    return
            now = self._now()
            if dec.bytes_decoded > decoded:
                last_byte = last_valid = now
                fed, rejected = dec.bytes_fed, Counter(dec.rejected)
            elif dec.bytes_fed > before:
                last_byte = now
            if now - last_byte > self.data_timeout:
                raise DeviceTimeout(
                    f"no scan data for {self.data_timeout} s on {self._name}: check that the "
                    "motor spins (PWM), the health status and " + _CHECK.format(baud=self.baudrate)
                )
            if now - last_valid > self.data_timeout:
                got = dec.rejected - rejected
                raise NoValidData(
                    f"no valid scan data for {self.data_timeout} s on {self._name} "
                    f"({_seen(dec.bytes_fed - fed, got)}): another device or the wrong baud "
                    "rate? " + _CHECK.format(baud=self.baudrate),
                    dec.bytes_fed - fed,
                    dict(got),
                )

    def stop(self) -> None:
        """Stop scanning and discard the bytes still in flight (read until the line is quiet)."""
        self._send(P.encode_request(P.Command.STOP))
        self._assembler = None
        self.scan_mode = None
        self._drain(quiet=0.05, limit=1.0)

    def _drain(self, quiet: float, limit: float) -> int:
        """Read and discard until `quiet` seconds pass without a byte (at most `limit` s)."""
        start = last = self._now()
        total = 0
        while self._now() - last < quiet and self._now() - start < limit:
            data = self.port.read(max(self.port.in_waiting, 1))
            if data:
                total += len(data)
                last = self._now()
        self.decoder.reset()
        return total

    def reset(self, boot_time: float = 2.0) -> bytes:
        """Reboot the core (the only way out of Protection Stop); return the boot banner."""
        self._assembler = None
        self.scan_mode = None
        self._send(P.encode_request(P.Command.RESET))
        banner = bytearray()
        start = last = self._now()
        while self._now() - start < boot_time:
            data = self.port.read(max(self.port.in_waiting, 1))
            if data:
                banner += data[: _BANNER_MAX - len(banner)]  # a boot banner is ~60 bytes
                last = self._now()
            elif banner and self._now() - last > 0.05:
                break
        self.decoder.reset()
        self._info = None
        self._modes = None
        return bytes(banner)

    def recover(self, mode: str | int | P.ScanMode | None = None, wait: float = 5.0) -> P.ScanMode:
        """Scan again after a fault ended the scan (see the module docstring); return the mode.

        `mode` defaults to the one last started. A port the driver opened is reopened, retried
        for up to `wait` seconds while its path is missing (`PortLost` after that).
        """
        chosen = mode if mode is not None else self._last_mode
        self._assembler = None
        self.scan_mode = None
        if self._url is not None:
            self._reopen(wait)
        self.reset()
        self.motor_running = False  # a reboot or power cycle restarts it at its default
        return self.start_scan(chosen)

    def _reopen(self, wait: float) -> None:
        with contextlib.suppress(serial.SerialException, OSError):  # already gone
            self.port.close()
        deadline = time.monotonic() + wait
        while True:
            try:
                self.port = _open(self._url, self.baudrate)
                break
            except RplidarError as exc:
                if time.monotonic() >= deadline:
                    raise PortLost(f"{exc} (waited {wait} s for it to come back)") from exc
                time.sleep(0.05)
        self.port.timeout = _POLL_S
        self._set_dtr(False)

    def close(self) -> None:
        """Stop scanning and the motor, then close the port if this driver opened it."""
        if getattr(self.port, "is_open", True):
            try:
                if self._assembler is not None:
                    self.stop()
                if self.motor_running:
                    self.stop_motor()
            finally:
                if self._owns_port:
                    self.port.close()

    def __enter__(self) -> RPLidar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _open(url: str, baudrate: int) -> Any:
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=_POLL_S)
    except (serial.SerialException, ValueError) as exc:
        raise RplidarError(
            f"cannot open {url!r}: {exc}; check the device path or URL "
            "(e.g. /dev/ttyUSB0, rfc2217://127.0.0.1:PORT, socket://HOST:PORT)"
        ) from exc


def _kind(answer_type: int) -> str:
    try:
        return P.AnswerType(answer_type).name
    except ValueError:
        return f"unknown (0x{answer_type:02X})"


def _describe(ev: P.Descriptor) -> str:
    """A descriptor as a user reads it: 'a DEVHEALTH reply (type 0x06, 3 bytes)'."""
    if ev.send_mode == P.SEND_MODE_MULTI:
        return f"a scan stream of {_kind(ev.data_type)} records (type 0x{ev.data_type:02X})"
    return f"a {_kind(ev.data_type)} reply (type 0x{ev.data_type:02X}, {ev.length} bytes)"


def _seen(received: int, rejected: Counter[str]) -> str:
    """What arrived meanwhile: 'received 0 bytes' or 'received 812 bytes, rejected ...'."""
    if not rejected:
        return f"received {received} bytes"
    reasons = ", ".join(f"{reason} {n}" for reason, n in rejected.most_common())
    return f"received {received} bytes, rejected {reasons}"
