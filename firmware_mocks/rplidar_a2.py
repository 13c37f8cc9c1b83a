"""RPLIDAR A2M8 firmware mock: the device half of the protocol, driven with explicit times.

A `SerialDevice` (see `firmware_mocks.device`): `receive(data, t)` takes host bytes, `transmit(t)`
returns what the device has put on its UART by `t`, one chunk per reply or measurement record
with the time it was ready (the transport adds the line time of every byte). It uses the wire
definitions of `dcl_hil.drivers.rplidar.protocol` in the device role. Behaviour follows
`shared/reference/rplidar-a2-protocol.md`; where the reference says [OPEN] the choice is a
constructor argument, documented below.

States: booting (after RESET: RX ignored, ASCII banner after `boot_time`), idle, scanning in a
mode, and Protection Stop (health status 2: queries answered, scan requests ignored, only RESET
leaves it). Any core request during a scan ends the scan first (§2.3); SET_MOTOR_PWM and
GET_ACC_BOARD_FLAG go to the accessory (USB adapter) board and leave the scan running [INF].

Motor: PWM via 0xF0 (accessory board reported as supported), target rotation
f = 10 Hz · pwm / 660 (at most 15 Hz), first-order spin-up with time constant `spin_up_tau`
(0.25 s: data ≈ 0.75 s after PWM on, inside the 1 s read timeout of the `rplidar` package); SCAN
and EXPRESS_SCAN send their descriptor at once and data only while the speed is within
`stable_tolerance` of the target; FORCE_SCAN sends data regardless. If `dtr_stops_motor` is set
(default), an asserted DTR stops the motor (A1 / SDK fallback semantics; transports without modem
lines never call `set_dtr`, and the line starts deasserted), otherwise DTR is ignored as on a
bare A2.

Samples are taken every µs-per-sample of the mode from the motor phase. Each `transmit`/`receive`
that completes records makes one batched `RangeSource.ranges(t, angle_cw)` call with the sample
times and the bearings the host will decode (raw encoder angle minus the optical offset of §5.4,
clockwise radians). The offset needs the distance, so the bearing uses the offset seen at that
raw angle two revolutions earlier (1° bins; 7° before that). This is exact for standard nodes,
where the device sends the compensated angle, and for legacy capsules, where the dθ sent is the
offset used. For ultra capsules, where the host computes the offset, it is within
off(d) − off(d two revolutions ago): nil in a static scene. Because of the two-revolution lag,
the mock's output (bytes and times) does not depend on how often `transmit` is called, provided
it is called at least once per revolution and the source's answers do not depend on how the
samples are batched (the bench's `LidarSource` keys its noise to the sample, so they do not).

Faults come from a schedule (`firmware_mocks.faults`): wrap the mock in `FaultySerial`, which
applies the wire kinds itself and calls `fault_started` / `fault_ended` here for the lidar kinds:
- `health`: GET_HEALTH answers `status` (warning | error) with `code`. An error is a Protection
  Stop (the scan ends, scan requests are ignored); RESET leaves it only once the fault has ended
  (while it lasts, the unit re-detects the fault at boot and reports it again). A warning is the
  live status of a condition: it clears by itself when the fault ends.
- `motor_stall`: the rotor jams: its target speed is 0 and it slows through the spin model
  (`spin_up_tau`); the scan goes on measuring at the phase of the slowing rotor, so samples get
  denser per degree and revolutions longer. Once it has slowed below `STOPPED_HZ`, Protection Stop
  with `STALL_ERROR_CODE`. When the jam clears the motor spins up to its PWM again; health stays
  Error until RESET (a RESET while still jammed and stopped reports the stall again).
- `reboot`: brown-out: the stream stops, output not yet on the line is lost, the request decoder
  restarts, and after `boot_time` the banner; then power-on defaults (`initial_pwm`, health good,
  no scan). `unplug`: powered off (nothing measured or heard) until it ends, then the same
  power-on as a reboot.
- `keep_streaming`: sets `keep_streaming`, which a serving endpoint reads: output streamed while
  no host holds the port stays in the port's buffer for the next host (`SerialEndpoint`). The
  mock itself never knows a host has gone, so it keeps scanning, as an A2 never sent STOP does.

Requests are never dropped as "busy": processing takes no time in the model and the reply is
ready `reply_delay` later, which is what a compliant client sees of the ≤ 1 ms window of §7.4.
Frames with a bad checksum are dropped without effect; unknown commands get no answer but,
like any core request, end a scan.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from dcl_hil.drivers.rplidar.protocol import (
    AnswerType,
    Command,
    ConfType,
    DeviceInfo,
    Health,
    Request,
    RequestDecoder,
    SampleRate,
    ScanMode,
    angle_offset_deg,
    encode_capsules,
    encode_conf_reply,
    encode_nodes,
    encode_response,
    encode_stream_descriptor,
    encode_ultra_rows,
)
from firmware_mocks.device import RangeSource
from firmware_mocks.faults.schedule import Fault

REQUESTS_KEPT = 1024  # `RplidarA2.requests_seen` keeps this many of the latest requests
STALL_ERROR_CODE = 0x0002  # invented [INF]: A-series health codes are undocumented (§3.7)
STOPPED_HZ = 0.1  # a jammed rotor slower than this has stopped: Protection Stop [INF]
_HEALTH_STATUS = {"warning": 1, "error": 2}
_OFFSET_BINS = 360
_SPARE_BIN = _OFFSET_BINS + 1  # written by samples without a return, never read
# optical offset per whole mm (< 16 m); float32 holds these k / 65536 exactly, in half the cache
_OFF_DEG_BY_MM = angle_offset_deg(np.arange(20000)).astype(np.float32)


@dataclass(frozen=True, slots=True)
class Profile:
    """What a unit reports: identity, scan modes, banner (§6)."""

    info: DeviceInfo
    modes: tuple[ScanMode, ...]
    typical_mode: int
    sample_rate: SampleRate
    conf_supported: bool
    fw_tag: str = "rtm"
    acc_board_flags: int = 1

    @property
    def banner(self) -> bytes:
        i = self.info
        return (
            f"RP LIDAR System.\r\nFirmware Ver {i.firmware_major}.{i.firmware_minor:02d} - "
            f"{self.fw_tag}, HW Ver {i.hardware}\r\nModel: {i.model:x}\r\n"
        ).encode("ascii")


_SERIAL = bytes.fromhex("A7D29BC1E8839EF2C0E69EF736601D05")
_MODES = (
    ScanMode(0, "Standard", 508.0, 16.0, AnswerType.MEASUREMENT),
    ScanMode(1, "Express", 254.0, 16.0, AnswerType.CAPSULED),
    ScanMode(2, "Boost", 127.0, 16.0, AnswerType.ULTRA_CAPSULED),
    ScanMode(3, "Sensitivity", 127.0, 16.0, AnswerType.ULTRA_CAPSULED),
    ScanMode(4, "Stability", 201.0, 16.0, AnswerType.ULTRA_CAPSULED),
)
A2M8 = Profile(DeviceInfo(0x28, 28, 1, 7, _SERIAL), _MODES, 3, SampleRate(508, 254), True)
A2M8_LEGACY = Profile(
    DeviceInfo(0x28, 20, 1, 2, _SERIAL), _MODES[:2], 1, SampleRate(508, 254), False
)


@dataclass(slots=True)
class _Scan:
    mode: ScanMode
    force: bool
    t_start: float
    next_k: int = 0  # index of the next sample to measure (time t_start + k · period)
    fresh: bool = True  # next capsule carries S = 1
    # measured samples not yet sent (capsule modes), in preallocated buffers from index lo on:
    # raw angle [deg], distance [mm, rounded], offset [deg, legacy capsules only]; the oldest is
    # sample number next_k - n_pending (its time is t_start + k · period, so needs no column)
    raw: np.ndarray = field(default_factory=lambda: np.empty(_PENDING_CAPACITY))
    mm: np.ndarray = field(default_factory=lambda: np.empty(_PENDING_CAPACITY, np.int64))
    off: np.ndarray = field(default_factory=lambda: np.empty(_PENDING_CAPACITY))
    lo: int = 0
    n_pending: int = 0

    def push(self, raw_deg: np.ndarray, d_mm: np.ndarray, off: np.ndarray | None) -> None:
        lo, n, k = self.lo, self.n_pending, len(raw_deg)
        if lo + n + k > len(self.raw):  # the end is reached: pending samples to the front
            size = max(len(self.raw), 2 * (n + k))
            self.raw, self.mm, self.off = (
                np.concatenate([a[lo : lo + n], np.empty(size - n, a.dtype)])
                for a in (self.raw, self.mm, self.off)
            )
            lo = self.lo = 0
        start, end = lo + n, lo + n + k
        self.raw[start:end] = raw_deg
        np.rint(d_mm, out=self.mm[start:end], casting="unsafe")  # integral floats: exact
        if off is not None:
            self.off[start:end] = off
        self.n_pending = n + k

    def drop(self, used: int) -> None:
        """Forget the oldest `used` samples (sent)."""
        self.n_pending -= used
        self.lo = self.lo + used if self.n_pending else 0


_PENDING_CAPACITY = 2048  # samples (≈ 0.26 s of Sensitivity); the buffers grow when needed
_BLOCK = 4096  # samples whose angles are computed at once while the motor is settled (0.5 s)


def _fault_health(fault: Fault) -> Health:
    return Health(_HEALTH_STATUS[fault.params["status"]], int(fault.params["code"]))


def _ready_time(chunk: tuple[float, bytes, bool]) -> float:
    return chunk[0]


class RplidarA2:
    """An RPLIDAR A2M8 on its USB adapter, as a `SerialDevice`.

    Parameters ([OPEN] choices of the reference are marked):
      source            the `RangeSource` queried for every sample
      profile           `A2M8` (fw 1.28, conf protocol) or `A2M8_LEGACY` (fw 1.20, no CONF)
      baudrate          UART rate (115200 for an A2M8)
      seed              seed of the noise generator (runs are deterministic)
      range_noise_m, range_noise_rel   range noise σ = abs + rel · d  [OPEN]
      min_range_m       closer returns are invalid (datasheet 0.15 m)
      boot_time         RESET → banner [OPEN, A1M8 measured 0.67 s]
      reply_delay       request → reply processing time [OPEN, 1–3 ms]
      record_delay      last sample → record handed to the UART
      spin_up_tau, stable_tolerance    motor model [OPEN]
      initial_pwm       PWM at power-up [OPEN]
      dtr_stops_motor   honour DTR (asserted = stop) where the transport carries it
      desired_rot_freq  (rpm, pwm_ref) reply to CONF 0x01, or None for silence [OPEN; default
                        silence, as the SDK then falls back to PWM 600 after a 2 s timeout]
    """

    def __init__(
        self,
        source: RangeSource,
        *,
        profile: Profile = A2M8,
        baudrate: int = 115200,
        seed: int = 0,
        range_noise_m: float = 0.002,
        range_noise_rel: float = 0.002,
        min_range_m: float = 0.15,
        boot_time: float = 0.67,
        reply_delay: float = 0.002,
        record_delay: float = 0.0001,
        spin_up_tau: float = 0.25,
        stable_tolerance: float = 0.05,
        initial_pwm: int = 0,
        dtr_stops_motor: bool = True,
        desired_rot_freq: tuple[int, int] | None = None,
    ) -> None:
        self.source = source
        self.profile = profile
        self.baudrate = baudrate
        self.range_noise_m = range_noise_m
        self.range_noise_rel = range_noise_rel
        self.min_range_m = min_range_m
        self.boot_time = boot_time
        self.reply_delay = reply_delay
        self.record_delay = record_delay
        self.spin_up_tau = spin_up_tau
        self.stable_tolerance = stable_tolerance
        self.dtr_stops_motor = dtr_stops_motor
        self.desired_rot_freq = desired_rot_freq
        self.initial_pwm = int(initial_pwm)
        self._rng = np.random.default_rng(seed)
        # range-noise draws due but not made (no noise configured): made before the generator's
        # next use, in one call, which leaves it exactly where drawing them one by one would
        self._owed_normals = 0
        self._requests = RequestDecoder()
        self._out: deque[tuple[float, bytes, bool]] = deque()  # (ready, bytes, is_record)
        self._scan: _Scan | None = None
        # `_out` may hold records readied after `_cut_at` only if a scan started since the last cut
        self._scanned_since_cut = False
        self._cut_at = float("-inf")
        self._booting_until = float("-inf")
        self.health = Health(0, 0)
        self.pwm = int(initial_pwm)
        self.dtr = False
        self.jammed = False  # a `motor_stall` in progress
        self._jam_stop_at = math.inf  # when the jammed, driven rotor will have stopped
        self._rotor_stopped = False  # it has (until the jam clears)
        self._health_faults: list[Fault] = []  # `health` faults in progress
        self.powered = True  # False while unplugged
        self.keep_streaming = False  # a `keep_streaming` fault in progress (read by endpoints)
        # motor segment: phase (revolutions) and speed (Hz) at t0, target speed
        self._t0, self._phi0, self._w0 = 0.0, 0.0, 0.0
        self._target = self._target_hz()
        # optical offset [deg] last seen per 1° raw-angle bin (7° before the first return), and
        # its state at the start of recent revolutions (see `_offset_guess`)
        self._offset_live = np.full(_SPARE_BIN + 1, 7.0)
        self._offset_turn = -(1 << 62)  # revolution of the newest sample in _offset_live
        self._offset_snaps: dict[int, np.ndarray] = {}
        self._block: tuple | None = None  # the angles of a block of samples, see `_angles`
        self._max_range_m = min(m.max_distance_m for m in profile.modes)
        # measured distances [mm] lie in [0, max range] (0 = no return) while min_range_m >= 0
        self._mm_in_range = self._max_range_m <= 40.96
        # the latest requests, oldest first (tests read them); bounded, as a server polled at
        # 10 Hz for a day would otherwise keep ~80 MB of them
        self.requests_seen: deque[Request] = deque(maxlen=REQUESTS_KEPT)
        self.ignored_bytes = 0
        self.records_sent = 0

    # -- SerialDevice ---------------------------------------------------------------------
    def receive(self, data: bytes, t: float) -> None:
        self._generate(t)
        if t < self._booting_until:
            self.ignored_bytes += len(data)
            return
        for req in self._requests.feed(data, t):
            if t < self._booting_until:  # a RESET earlier in this chunk: the rest is lost
                self.ignored_bytes += 2 + len(req.payload)
                continue
            self.requests_seen.append(req)
            self._handle(req, t)

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        self._generate(t)
        due = [c for c in self._out if c[0] <= t]
        if not due:
            return []
        if len(due) == len(self._out):
            self._out.clear()
        else:
            self._out = deque(c for c in self._out if c[0] > t)
        # replies of the accessory board can be queued between records: hand out in time order
        if len(due) > 1:
            due.sort(key=_ready_time)
        return [(t_ready, data) for t_ready, data, _ in due if data]

    def set_dtr(self, level: bool, t: float) -> None:
        self._generate(t)
        self.dtr = bool(level)
        self._set_motor(t)

    # -- faults (hooks of `firmware_mocks.faults.FaultySerial`) ----------------------------
    def fault_started(self, fault: Fault, t: float) -> None:
        """A scheduled fault begins at `t` (see the module docstring for each kind)."""
        self._generate(t)
        kind = fault.kind
        if kind == "health":
            self._health_faults.append(fault)
            self.health = _fault_health(fault)
            if self.health.status == 2:
                self._end_scan(t)
        elif kind == "motor_stall":
            self._set_motor(t, jammed=True)
        elif kind == "reboot":
            self._power_on(t)
        elif kind == "unplug":
            self._power_off(t)
            self.powered = False
            self._booting_until = math.inf  # hears nothing until plugged in again
            self._set_motor(t, pwm=0)
        elif kind == "keep_streaming":
            self.keep_streaming = True

    def fault_ended(self, fault: Fault, t: float) -> None:
        self._generate(t)
        kind = fault.kind
        if kind == "health":
            self._health_faults.remove(fault)
            if self.health.status == 1:  # live: what is left (an error latches until RESET)
                self.health = self._boot_health()
                if self.health.status == 2:
                    self._end_scan(t)
        elif kind == "motor_stall":
            self._jam_stop_at, self._rotor_stopped = math.inf, False
            self._set_motor(t, jammed=False)
        elif kind == "unplug":
            self.powered = True
            self._power_on(t)
        elif kind == "keep_streaming":
            self.keep_streaming = False

    def _power_off(self, t: float) -> None:
        """The core stops at `t`: scan ended, output not yet on the line lost."""
        self._end_scan(t)
        self._out = deque(c for c in self._out if c[0] <= t)
        self._requests.reset()

    def _power_on(self, t: float) -> None:
        """A brown-out or plug-in at `t`: boot banner after `boot_time`, power-on defaults."""
        self._power_off(t)
        self.health = self._boot_health()
        self._set_motor(t, pwm=self.initial_pwm)
        self._booting_until = t + self.boot_time
        self._out.append((self._booting_until, self.profile.banner, False))

    def _boot_health(self) -> Health:
        """What the core reports after booting: a fault still present is detected again."""
        if self._health_faults:  # overlapping ones: the latest to start
            return _fault_health(self._health_faults[-1])
        if self._rotor_stopped:
            return Health(2, STALL_ERROR_CODE)
        return Health(0, 0)

    def _set_motor(self, t: float, *, pwm: int | None = None, jammed: bool | None = None) -> None:
        self._rebase(t)
        if pwm is not None:
            self.pwm = pwm
        if jammed is not None:
            self.jammed = jammed
        self._target = self._target_hz()
        driven = self.pwm > 0 and not (self.dtr_stops_motor and self.dtr)
        if self.jammed and driven and not self._rotor_stopped and self._jam_stop_at == math.inf:
            # the firmware notices the stall once the driven rotor has slowed to a stop
            self._jam_stop_at = t + self.spin_up_tau * math.log(max(self._w0 / STOPPED_HZ, 1.0))

    def _protection_stop(self, t: float) -> None:
        """The jammed rotor has stopped at `t`."""
        self._jam_stop_at, self._rotor_stopped = math.inf, True
        self.health = Health(2, STALL_ERROR_CODE)
        self._end_scan(t)

    # -- motor ------------------------------------------------------------------------------
    def _target_hz(self) -> float:
        if self.jammed or (self.dtr_stops_motor and self.dtr) or self.pwm <= 0:
            return 0.0
        return min(15.0, 10.0 * self.pwm / 660.0)

    def _rebase(self, t: float) -> None:
        self._phi0 = float(self.phase(np.array([t]))[0])
        self._w0 = self.speed(t)
        self._t0 = t

    def speed(self, t: float) -> float:
        """Rotation frequency [Hz] at `t`."""
        decay = math.exp(-max(t - self._t0, 0.0) / self.spin_up_tau)
        return self._target + (self._w0 - self._target) * decay

    def phase(self, t: np.ndarray) -> np.ndarray:
        """Unwrapped rotor phase [revolutions] at times `t` (clockwise, raw encoder zero)."""
        t = np.asarray(t, float)
        return self._phase(t, float(t.min()) if t.size else 0.0)

    def _phase(self, t: np.ndarray, t_min: float) -> np.ndarray:
        """`phase(t)` given the earliest of the times (the sampler knows it)."""
        tau, w_t = self.spin_up_tau, self._target
        lag = (self._w0 - w_t) * tau  # phase the spin-up lags (or leads) the steady motor by
        if t.size and t_min - self._t0 > 40 * tau:  # settled: exp(-40) is below 1e-17
            return (self._phi0 + lag) + w_t * (t - self._t0)
        dt = np.maximum(t - self._t0, 0.0)
        return self._phi0 + w_t * dt + lag * (1.0 - np.exp(-dt / tau))

    def _stable_from(self) -> float:
        target = self._target
        if target <= 0:
            return math.inf
        dev = abs(self._w0 - target)
        tol = self.stable_tolerance * target
        return self._t0 if dev <= tol else self._t0 + self.spin_up_tau * math.log(dev / tol)

    # -- requests ---------------------------------------------------------------------------
    def _reply(self, t: float, data: bytes) -> None:
        self._out.append((t + self.reply_delay, data, False))

    def _handle(self, req: Request, t: float) -> None:
        cmd = req.cmd
        if cmd == Command.SET_MOTOR_PWM:
            if len(req.payload) == 2:
                self._set_motor(t, pwm=min(struct.unpack("<H", req.payload)[0], 1023))
            return
        if cmd == Command.GET_ACC_BOARD_FLAG:
            payload = struct.pack("<I", self.profile.acc_board_flags)
            self._reply(t, encode_response(AnswerType.ACC_BOARD_FLAG, payload))
            return
        self._end_scan(t)  # any core request ends a scan (§2.3)
        if cmd == Command.RESET:
            self._out = deque(c for c in self._out if c[0] <= t)
            self._requests.reset()
            self.health = self._boot_health()
            self._booting_until = t + self.boot_time
            self._out.append((self._booting_until, self.profile.banner, False))
        elif cmd == Command.GET_INFO:
            self._reply(t, encode_response(AnswerType.DEVINFO, self.profile.info.to_bytes()))
        elif cmd == Command.GET_HEALTH:
            self._reply(t, encode_response(AnswerType.DEVHEALTH, self.health.to_bytes()))
        elif cmd == Command.GET_SAMPLERATE:
            rate = self.profile.sample_rate.to_bytes()
            self._reply(t, encode_response(AnswerType.SAMPLE_RATE, rate))
        elif cmd == Command.GET_LIDAR_CONF:
            self._conf(req.payload, t)
        elif cmd in (Command.SCAN, Command.FORCE_SCAN):
            standard = next(m for m in self.profile.modes if m.answer_type == 0x81)
            self._start(standard, cmd == Command.FORCE_SCAN, t)
        elif cmd == Command.EXPRESS_SCAN and len(req.payload) == 5:
            working_mode = req.payload[0]
            wanted = 1 if working_mode == 0 else working_mode
            mode = next((m for m in self.profile.modes if m.id == wanted), None)
            if mode is not None and mode.answer_type != AnswerType.MEASUREMENT:
                self._start(mode, False, t)
        # STOP and unknown commands: nothing more (the scan has ended)

    def _start(self, mode: ScanMode, force: bool, t: float) -> None:
        if self.health.status == 2:
            return  # Protection Stop ignores scan requests
        t_start = t + self.reply_delay
        self._out.append((t_start, encode_stream_descriptor(mode.answer_type), False))
        self._scan = _Scan(mode, force, t_start)
        self._scanned_since_cut = True

    def _end_scan(self, t: float | None) -> None:
        """Stop measuring; records measured but not yet handed to the UART by `t` are dropped."""
        self._scan = None
        if t is None:
            return
        # only when records may be due after t: a chunk of N requests must not cost N passes
        if self._scanned_since_cut or t < self._cut_at:
            self._out = deque(c for c in self._out if not (c[2] and c[0] > t))
        self._scanned_since_cut, self._cut_at = False, t

    def _conf(self, payload: bytes, t: float) -> None:
        if not self.profile.conf_supported or len(payload) < 4:
            return
        conf_type = struct.unpack_from("<I", payload)[0]
        value: bytes | None = None
        if conf_type == ConfType.SCAN_MODE_COUNT:
            value = struct.pack("<H", len(self.profile.modes))
        elif conf_type == ConfType.SCAN_MODE_TYPICAL:
            value = struct.pack("<H", self.profile.typical_mode)
        elif conf_type == ConfType.DESIRED_ROT_FREQ and self.desired_rot_freq is not None:
            value = struct.pack("<HH", *self.desired_rot_freq)
        elif len(payload) >= 6:
            mode_id = struct.unpack_from("<H", payload, 4)[0]
            mode = next((m for m in self.profile.modes if m.id == mode_id), None)
            if mode is None:
                return
            if conf_type == ConfType.SCAN_MODE_US_PER_SAMPLE:
                value = struct.pack("<I", round(mode.us_per_sample * 256))
            elif conf_type == ConfType.SCAN_MODE_MAX_DISTANCE:
                value = struct.pack("<I", round(mode.max_distance_m * 256))
            elif conf_type == ConfType.SCAN_MODE_ANS_TYPE:
                value = bytes([mode.answer_type])
            elif conf_type == ConfType.SCAN_MODE_NAME:
                value = mode.name.encode("ascii") + b"\0"
        if value is not None:
            self._reply(t, encode_conf_reply(conf_type, value))

    # -- measurement ------------------------------------------------------------------------
    def _generate(self, t: float) -> None:
        """Measure every sample due by `t` (one source call), then queue complete records."""
        if self._jam_stop_at <= t:  # the jammed rotor stops on the way: measure up to then
            at, self._jam_stop_at = self._jam_stop_at, math.inf
            self._generate(at)
            self._protection_stop(at)
        sc = self._scan
        if sc is None:
            return
        self._sample(sc, t)
        self._assemble(sc)

    def _sample(self, sc: _Scan, t: float) -> None:
        period = sc.mode.us_per_sample * 1e-6
        k_last = math.floor((t - sc.t_start) / period + 1e-9)
        if k_last < sc.next_k:
            return
        if not (sc.force or self.jammed):  # a jammed rotor slows under a running scan
            t_ok = self._stable_from()
            k_ok = k_last + 1
            if t_ok < math.inf:
                k_ok = min(k_ok, math.ceil((t_ok - sc.t_start) / period - 1e-9))
            if k_ok > sc.next_k:  # samples due while the rotation was unstable are lost
                sc.next_k, sc.fresh, sc.n_pending = k_ok, True, 0
                if k_ok > k_last:
                    return
        standard = sc.mode.answer_type == AnswerType.MEASUREMENT
        first = sc.next_k - 1 if standard else sc.next_k  # standard: one more for the S flag
        t_all, turns, raw_deg, bins = self._angles(sc, period, first, k_last)
        sc.next_k = k_last + 1
        if standard:
            t_k, raw_deg = t_all[1:], raw_deg[1:]
            d_mm, quality, bearing, _ = self._measure(
                t_k, raw_deg, turns[1:], bins[1:], AnswerType.MEASUREMENT
            )
            ang = np.where(d_mm > 0, bearing % 360.0, raw_deg)  # device compensates valid only
            data = encode_nodes(turns[1:] > turns[:-1], quality, ang * 64 + 0.5, d_mm * 4 + 0.5)
            ready = (t_k + self.record_delay).tolist()
            self._out.extend((r, data[5 * i : 5 * i + 5], True) for i, r in enumerate(ready))
            self.records_sent += len(ready)
            return
        d_mm, _, _, off = self._measure(t_all, raw_deg, turns, bins, sc.mode.answer_type)
        sc.push(raw_deg, d_mm, off if sc.mode.answer_type == AnswerType.CAPSULED else None)

    def _angles(
        self, sc: _Scan, period: float, first: int, last: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(time, revolution, raw angle [deg], 1° bin) of samples `first..last` of the scan.

        They depend only on the sample number and the motor segment, so they are computed for a
        block of `_BLOCK` samples at once and each call slices them: the same element-wise
        operations, hence the same values, as computing each batch on its own. `_phase` picks
        its formula by the batch's first time, so a block serves only batches that pick its own.
        """
        key = (period, self._t0, self._phi0, self._w0, self._target)  # what the phase depends on
        settled = (sc.t_start + period * first) - self._t0 > 40 * self.spin_up_tau  # as `_phase`
        block = self._block
        if (
            block is None
            or block[0] is not sc
            or block[1] != key
            or block[2] != settled
            or not block[3] <= first <= last < block[4]
        ):
            end = max(last + 1, first + _BLOCK)
            block = (sc, key, settled, first, end, *self._angles_of(sc, period, first, end))
            self._block = block
        a, b = first - block[3], last + 1 - block[3]
        return block[5][a:b], block[6][a:b], block[7][a:b], block[8][a:b]

    def _angles_of(
        self, sc: _Scan, period: float, first: int, end: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        t = sc.t_start + period * np.arange(first, end)
        ph = self._phase(t, sc.t_start + period * first)  # t[0], as numpy computes it
        turns = np.floor(ph)
        raw_deg = (ph - turns) * 360.0  # ph - floor(ph) is exact: ph % 1.0, 3 times faster
        return t, turns, raw_deg, raw_deg.astype(np.int64)  # 1° bins

    def _assemble(self, sc: _Scan) -> None:
        """Turn complete capsules of the pending samples into records."""
        capsuled = sc.mode.answer_type == AnswerType.CAPSULED
        per = 32 if capsuled else 96
        m = (sc.n_pending - (0 if capsuled else 1)) // per  # ultra: needs the next capsule's major
        if m <= 0:
            return
        used = m * per
        # a capsule or two: Python's round() is numpy's rint (half to even), as are the products
        lo = sc.lo
        if m == 1:
            start_q6 = [round(sc.raw.item(lo) * 64.0)]
        else:
            start_q6 = [round(a * 64.0) for a in sc.raw[lo : lo + used : per].tolist()]
        flags = [int(sc.fresh)] + [0] * (m - 1)
        sc.fresh = False
        k0 = sc.next_k - sc.n_pending  # sample number of the oldest pending sample
        if capsuled:
            mm = sc.mm[lo : lo + used].reshape(m, per)
            dq3 = np.where(mm > 0, np.rint(sc.off[lo : lo + used] * 8).reshape(m, per), 0)
            data = encode_capsules(start_q6, flags, mm, dq3)
            ready_k = range(k0 + per - 1, k0 + used, per)  # a capsule's last sample
        else:
            # a capsule and the next one's first sample are a row of the buffer (the usual one
            # capsule: a slice; more: overlapping rows, a view per=96 samples apart)
            buf = sc.mm
            if m == 1:
                rows = buf[lo : lo + per + 1]
            else:
                rows = np.ndarray(
                    (m, per + 1),
                    buf.dtype,
                    buf,
                    lo * buf.itemsize,
                    (per * buf.itemsize, buf.itemsize),
                )
            in_range = self._mm_in_range and self.min_range_m >= 0
            data = encode_ultra_rows(start_q6, flags, rows, in_range=in_range)
            ready_k = range(k0 + per, k0 + used + 1, per)  # the next capsule's first sample
        t0, period, delay = sc.t_start, sc.mode.us_per_sample * 1e-6, self.record_delay
        if m == 1:
            self._out.append((t0 + period * ready_k[0] + delay, data, True))
        else:
            size = len(data) // m
            self._out.extend(
                (t0 + period * k + delay, data[i * size : (i + 1) * size], True)
                for i, k in enumerate(ready_k)
            )
        self.records_sent += m
        sc.drop(used)

    def _measure(
        self,
        t_k: np.ndarray,
        raw_deg: np.ndarray,
        turns: np.ndarray,
        bins: np.ndarray,
        atype: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(distance mm, quality 0..63, bearing deg CW, offset deg) at raw angles `raw_deg`
        (in 1° `bins`)."""
        first, last = int(turns[0]), int(turns[-1])  # revolutions of the batch
        off = self._offset_guess(bins, turns, first, last)
        if atype == AnswerType.CAPSULED:
            off = np.round(np.clip(off, 0.0, 63 / 8) * 8) / 8  # the dθ actually sent
        bearing = raw_deg - off
        d_m, quality = self.source.ranges(t_k, np.deg2rad(bearing))
        d_m = np.asarray(d_m, float)
        if self.range_noise_m or self.range_noise_rel:
            noise = self._draw().standard_normal(d_m.shape)
            noisy = d_m + noise * (self.range_noise_m + self.range_noise_rel * d_m)
            ok = (d_m > 0) & (noisy >= self.min_range_m) & (noisy <= self._max_range_m)
        elif self.min_range_m > 0:  # noise · 0 adds ±0, which changes no value that passes `ok`
            self._owed_normals += d_m.size
            noisy = d_m
            ok = (d_m >= self.min_range_m) & (d_m <= self._max_range_m)  # implies d_m > 0
        else:
            self._owed_normals += d_m.size
            noisy = d_m
            ok = (d_m > 0) & (d_m <= self._max_range_m)  # NaN: False
        d_mm = np.where(ok, noisy * 1000.0, 0.0)
        self._offset_learn(bins, turns, first, last, ok, d_mm)
        if atype == AnswerType.MEASUREMENT:
            quality = np.where(ok, quality, 0)
        return d_mm, quality, bearing, off

    def _offset_guess(
        self, bins: np.ndarray, turns: np.ndarray, first: int, last: int
    ) -> np.ndarray:
        """Offset to cast each ray with: what its bin saw up to two revolutions earlier.

        Samples of revolution r use the state after revolutions <= r-2 were measured, which is
        known before this batch whenever `transmit` runs at least once per revolution: the
        output then does not depend on how often `transmit` is called.
        """
        if first == last:  # the usual batch: within one revolution
            return self._offset_state(first)[bins]
        out = np.empty(len(bins))
        for r in range(first, last + 1):
            seg = turns == r
            out[seg] = self._offset_state(r)[bins[seg]]
        return out

    def _offset_state(self, r: int) -> np.ndarray:
        """The offset table after revolutions <= r-2 were learnt."""
        snap = self._offset_snaps.get(r - 1)
        if snap is None:  # no sample of r-1 was learnt
            snap = self._offset_snaps[r] if self._offset_turn >= r else self._offset_live
        return snap

    def _offset_learn(
        self,
        bins: np.ndarray,
        turns: np.ndarray,
        first: int,
        last: int,
        ok: np.ndarray,
        d_mm: np.ndarray,
    ) -> None:
        for r in range(first, last + 1):
            if r > self._offset_turn:  # entering revolution r: keep the state after <= r-1
                self._offset_snaps[r] = self._offset_live.copy()
                self._offset_turn = r
                for old in [k for k in self._offset_snaps if k < r - 2]:
                    del self._offset_snaps[old]
            if first == last:  # the usual: no-return samples write the spare bin, in order
                where = np.where(ok, bins, _SPARE_BIN)
                self._offset_live[where] = _OFF_DEG_BY_MM[d_mm.astype(np.int64)]
            else:
                seg = (turns == r) & ok
                self._offset_live[bins[seg]] = _OFF_DEG_BY_MM[d_mm[seg].astype(np.int64)]

    def _draw(self) -> np.random.Generator:
        """The noise and fault generator, once the range-noise draws owed are made."""
        while self._owed_normals:  # in bounded chunks: after an hour of scans it is 28 M draws
            n = min(self._owed_normals, 1 << 16)
            self._rng.standard_normal(n)
            self._owed_normals -= n
        return self._rng

    # -- conveniences -----------------------------------------------------------------------
    def state(self, t: float) -> str:
        """ "off", "booting", "protection_stop", "scanning" or "idle" at time `t`."""
        if not self.powered:
            return "off"
        if t < self._booting_until:
            return "booting"
        if self.health.status == 2:
            return "protection_stop"
        return "idle" if self._scan is None else "scanning"

    @property
    def scanning(self) -> ScanMode | None:
        """The mode being scanned, or None."""
        return None if self._scan is None else self._scan.mode
