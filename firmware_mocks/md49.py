"""Devantech MD49 dual motor board, as seen from its serial port (`SerialDevice`).

What it does, from the reference (§2, §3.1, §8.3):

- the command parser of `md49_protocol.CommandParser` (no resync on 0x00 data bytes);
- speed modes 0–3 with the documented turn mixing (`turn_sign` configurable, +1 = the doc);
- acceleration ramps: every 16 ms each motor output moves `min(accel, |target − output|)` units
  toward its target (ticks on a fixed 16 ms grid from the board's start);
- regulator on: output-shaft speed = `rated_rpm` · output/127 (a speed target); off: output is a
  power level, speed follows `no_load_rpm` · output/127 through a first-order lag `motor_tau`;
- the 2 s serial timeout (any complete valid command refreshes it [INF]); on expiry the outputs and
  the speed registers go to stop;
- error bits: under 16 V / over 30 V of the supply (with the doc's 18 V / 28 V release), short/trip
  bits latched until a power cycle; a faulted motor stops;
- encoder counters: `floor(motor-side angle · CPR / 2π)` from a `WheelSource` (or from the board's
  own integrated speeds when no source is given), zeroed by RESET ENCODERS, int32-wrapped on the
  wire;
- replies latched when the command byte completes, ready `turnaround` s later.

Wrong host baud → garbage: that is the transport's job (`TimedWire`/`SerialEndpoint` resample at
`baudrate`, the jumper setting), exactly as a real UART would garble it.

Conventions: motor 1 drives the left wheel unless `swap`; `invert[k]` says motor k+1 turns its wheel
backward for a positive output (mirror-mounted). `wheel_speed_targets(t)` returns (left, right)
output-shaft rad/s, positive = rolling the robot forward, after all of the above — a simulated
robot's wheel joints follow it. Choice [INF]: SET MODE resets both speed registers to the new mode's
stop value, so a mode change never reinterprets an old byte as full speed.

Faults (`firmware_mocks.faults`, through `fault_started` / `fault_ended`; wrap the board in a
`FaultySerial` to schedule them; `fault_counters` says what they cost):

- `no_reply`: the board's receiver hears nothing: commands are neither answered nor applied, so they
  do not refresh the 2 s timeout either (a longer silence stops the motors, as on a real board whose
  RX line is cut); replies not yet on the wire when it starts are lost;
- `short_reply{keep}`: every reply latched while it lasts is cut to its first `keep` bytes;
- `voltage{volts}`: the supply sags (or surges) to `volts` (the latest such fault wins); the error
  bits set and release at the doc's thresholds; at the end the supply is back at the nominal
  `volts` the board was made with;
- `motor_fault{motor, fault}`: MOTOR k SHORT / TRIP is latched and motor k stops; the end of the
  fault (the short gone) does not clear it: per the doc only a power cycle (`unplug`) does;
- `timeout` (instant): the 2 s watchdog fires now, exactly as on expiry (not when the host
  disabled it, nor twice);
- `unplug`: power off (outputs stop, no answers); at the end the board powers on in its power-on
  state: registers at their defaults, error bits cleared, encoders at zero, timeout timer restarted.
"""

from __future__ import annotations

import collections
import math
from typing import TYPE_CHECKING

from dcl_hil.drivers.encoder import md49_protocol as p
from dcl_hil.transport.uart import byte_time
from firmware_mocks.device import WheelSource

if TYPE_CHECKING:
    from firmware_mocks.faults.schedule import Fault

TICK = 0.016  # acceleration step period [s]
RPM_TO_RAD_S = 2.0 * math.pi / 60.0
NO_LOAD_CURRENT = 0.5  # [A] at full no-load speed


class MD49Board:
    """An MD49 board with two EMG49 motors (see module docstring)."""

    def __init__(
        self,
        wheels: WheelSource | None = None,
        *,
        baudrate: int = 38400,
        counts_per_rev: int = 980,
        turnaround: float = 1e-3,
        volts: float = 24.0,
        version: int = 1,
        turn_sign: int = 1,
        swap: bool = False,
        invert: tuple[bool, bool] = (False, False),
        rated_rpm: float = 122.0,
        no_load_rpm: float = 143.0,
        motor_tau: float = 0.1,
        serial_timeout: float = 2.0,
    ) -> None:
        self.wheels = wheels
        self.baudrate = baudrate
        self.counts_per_rev = counts_per_rev
        self.turnaround = turnaround
        self.version = version
        self.turn_sign = turn_sign
        self.swap = swap
        self.invert = invert
        self.rated_rpm = rated_rpm
        self.no_load_rpm = no_load_rpm
        self.motor_tau = motor_tau
        self.serial_timeout = serial_timeout
        self.nominal_volts = volts
        self.parser = p.CommandParser()
        self.volts = volts
        self._sags: list[Fault] = []  # voltage faults in progress, oldest first
        self._keep: list[int] = []  # short_reply faults in progress: bytes each lets through
        self._deaf = 0  # no_reply faults in progress
        self._powered = True
        self._angle = [0.0, 0.0]  # motor shaft angles [rad] (motor order)
        self._t = 0.0
        self.timeouts = 0
        self.speed_commands = 0
        self.fault_counters: collections.Counter[str] = collections.Counter()
        self._offset = [0, 0]  # a new board counts the wheel source's angles as they are
        self._power_on()

    def _power_on(self) -> None:
        """The board's state when power comes (at construction and at the end of an `unplug`)."""
        # registers
        self.mode = 0
        self.accel = 5
        self.regulator = True
        self.timeout_enabled = True
        self.speed1 = p.stop_byte(0)
        self.speed2 = p.stop_byte(0)
        self._latched_errors = 0
        self._volt_error = 0
        self._set_volts(self._supply())
        # motor state (motor order, signed units / motor-shaft rad/s)
        self.output = [0, 0]
        self._omega = [0.0, 0.0]
        self._tick = math.floor(self._t / TICK + 1e-9) + 1  # index of the next 16 ms ramp tick
        self._last_command = self._t
        self._timed_out = False
        self._outbox: list[tuple[float, bytes]] = []
        self._targets_key: tuple | None = None
        self._targets_value = (0, 0)
        # quiet: settled with the regulator on, so until `_quiet_until` (the serial timeout) only
        # the angles move, at `_quiet_omega`; a command (but a query or a speed it already has),
        # a voltage or a fault ends it
        self._quiet_until = -math.inf
        self._quiet_omega = (0.0, 0.0)
        self._wheels_now: tuple[float, float] | None = None  # wheel_speed_targets of _omega
        self._coasted = False  # quiet steps taken since `_tick` was last brought up to date

    # -- SerialDevice ---------------------------------------------------------------------------
    def receive(self, data: bytes, t: float) -> None:
        if self._deaf:
            self.fault_counters["no_reply_host_bytes"] += len(data)
            return
        bt = byte_time(self.baudrate)
        n = len(data)
        for event in self.parser.feed(data):
            t_byte = t - (n - 1 - event.index) * bt
            self._advance(max(t_byte, self._t))
            self._apply(event.command, event.data)

    def transmit(self, t: float) -> list[tuple[float, bytes]]:
        ready = [chunk for chunk in self._outbox if chunk[0] <= t]
        self._outbox = self._outbox[len(ready) :]
        return ready

    def next_ready(self) -> float:
        """When the oldest queued answer is ready (inf if none): lets a transport skip idle
        services."""
        return self._outbox[0][0] if self._outbox else math.inf

    def set_dtr(self, level: bool, t: float) -> None:
        """The MD49 has no modem lines."""

    # -- for the world and for tests ------------------------------------------------------------
    def wheel_speed_targets(self, t: float) -> tuple[float, float]:
        """(left, right) output-shaft angular velocity [rad/s] at `t`, positive forward.

        Asked on every physics step: between speed changes it is the same tuple, and while the
        board is settled with a wheel source (the counts come from the wheels, not from the
        board's own angles) only its clock moves.
        """
        if self._t < t < self._quiet_until and self.wheels is not None:
            self._t = t
            self._coasted = True
            return self._wheels_now  # type: ignore[return-value]
        self._advance(t)
        if self._wheels_now is None:
            self._wheels_now = self._wheel_speeds()
        return self._wheels_now

    def _wheel_speeds(self) -> tuple[float, float]:
        wheel = [-w if inv else w for w, inv in zip(self._omega, self.invert, strict=True)]
        return (wheel[1], wheel[0]) if self.swap else (wheel[0], wheel[1])

    def counts(self, t: float) -> tuple[int, int]:
        """(encoder 1, encoder 2) as the board's int32 registers hold them at `t`."""
        self._advance(t)
        raw = self._raw_counts(t)
        return (
            p.wrap_int32(raw[0] - self._offset[0]),
            p.wrap_int32(raw[1] - self._offset[1]),
        )

    def _set_volts(self, volts: float) -> None:
        """Supply voltage; sets/clears UNDER 16V (release ≥ 18 V) and OVER 30V (release ≤ 28 V)."""
        self._quiet_until = -math.inf
        self.volts = volts
        if volts < 16.0:
            self._volt_error |= p.ERR_UNDER_16V
        elif volts >= 18.0:
            self._volt_error &= ~p.ERR_UNDER_16V
        if volts > 30.0:
            self._volt_error |= p.ERR_OVER_30V
        elif volts <= 28.0:
            self._volt_error &= ~p.ERR_OVER_30V

    def _supply(self) -> float:
        """The supply voltage: the latest voltage fault in progress, else the nominal one."""
        return float(self._sags[-1].params["volts"]) if self._sags else self.nominal_volts

    @property
    def error_byte(self) -> int:
        return self._volt_error | self._latched_errors

    # -- fault hooks (see the module docstring) -------------------------------------------------
    def fault_started(self, fault: Fault, t: float) -> None:
        self._advance(max(t, self._t))
        self._quiet_until = -math.inf
        kind, params = fault.kind, fault.params
        if kind == "no_reply":
            self._deaf += 1
            lost = [chunk for chunk in self._outbox if chunk[0] >= t]
            self._outbox = self._outbox[: len(self._outbox) - len(lost)]
            self.fault_counters["no_reply_replies_lost"] += len(lost)
        elif kind == "short_reply":
            self._keep.append(int(params["keep"]))
        elif kind == "voltage":
            self._sags.append(fault)
            self._set_volts(self._supply())
        elif kind == "motor_fault":
            bit = {
                (1, "short"): p.ERR_MOTOR1_SHORT,
                (2, "short"): p.ERR_MOTOR2_SHORT,
                (1, "trip"): p.ERR_MOTOR1_TRIP,
                (2, "trip"): p.ERR_MOTOR2_TRIP,
            }[(params["motor"], params["fault"])]
            self._latched_errors |= bit
        elif kind == "timeout":
            if self._powered and self.timeout_enabled and not self._timed_out:
                self._time_out()
        elif kind == "unplug":
            self._powered = False
            self._outbox.clear()
            self.output = [0, 0]
            if self.regulator:
                self._omega = [0.0, 0.0]
        self._wheels_now = None

    def fault_ended(self, fault: Fault, t: float) -> None:
        self._advance(max(t, self._t))
        self._quiet_until = -math.inf
        kind = fault.kind
        if kind == "no_reply":
            self._deaf -= 1
        elif kind == "short_reply":
            self._keep.remove(int(fault.params["keep"]))
        elif kind == "voltage":
            self._sags.remove(fault)
            self._set_volts(self._supply())
        elif kind == "unplug":
            self._powered = True
            self.parser.power_off()
            self._power_on()
            self._offset = self._raw_counts(self._t)  # the encoders count from 0
        self._wheels_now = None

    # -- command handling -----------------------------------------------------------------------
    def _apply(self, command: p.Command, data: int | None) -> None:
        quiet = self._quiet_until > self._t
        same_targets = quiet and not self._timed_out  # ... if no register changes
        self._quiet_until = -math.inf
        self._last_command = self._t
        self._timed_out = False
        C = p.Command
        if command in p.REPLY_LENGTH:
            reply = p.encode_reply(command, self._register(command))
            if self._keep:
                keep = min(self._keep)
                self.fault_counters["short_reply_cut_bytes"] += max(len(reply) - keep, 0)
                reply = reply[:keep]
            if reply:
                self._outbox.append((self._t + self.turnaround, reply))
            if quiet:  # a query changes no register: still settled, until the new timeout
                self._quiet_until = self._expiry()
        elif command is C.SET_SPEED_1:
            if same_targets and data == self.speed1:  # the same speed again: as a query
                self._quiet_until = self._expiry()
            self.speed1 = data  # type: ignore[assignment]
            self.speed_commands += 1
        elif command is C.SET_SPEED_2_TURN:
            if same_targets and data == self.speed2:
                self._quiet_until = self._expiry()
            self.speed2 = data  # type: ignore[assignment]
            self.speed_commands += 1
        elif command is C.SET_ACCELERATION:
            if 1 <= data <= 10:  # type: ignore[operator]
                self.accel = data  # type: ignore[assignment]
        elif command is C.SET_MODE:
            if data in (0, 1, 2, 3):
                self.mode = data  # type: ignore[assignment]
                self.speed1 = self.speed2 = p.stop_byte(self.mode)
        elif command is C.RESET_ENCODERS:
            self._offset = self._raw_counts(self._t)
        elif command in (C.DISABLE_REGULATOR, C.ENABLE_REGULATOR):
            self.regulator = command is C.ENABLE_REGULATOR
        elif command in (C.DISABLE_TIMEOUT, C.ENABLE_TIMEOUT):
            self.timeout_enabled = command is C.ENABLE_TIMEOUT

    def _register(self, command: p.Command) -> int | tuple[int, ...]:
        C = p.Command
        t = self._t
        if command is C.GET_ENCODERS:
            return self.counts(t)
        if command is C.GET_ENCODER_1:
            return self.counts(t)[0]
        if command is C.GET_ENCODER_2:
            return self.counts(t)[1]
        currents = [self._current_byte(k) for k in (0, 1)]
        return {
            C.GET_SPEED_1: self.speed1,
            C.GET_SPEED_2: self.speed2,
            C.GET_VOLTS: int(self.volts),
            C.GET_CURRENT_1: currents[0],
            C.GET_CURRENT_2: currents[1],
            C.GET_VERSION: self.version,
            C.GET_ACCELERATION: self.accel,
            C.GET_MODE: self.mode,
            C.GET_VI: (int(self.volts), currents[0], currents[1]),
            C.GET_ERROR: self.error_byte,
        }[command]

    def _current_byte(self, k: int) -> int:
        full = self.no_load_rpm * RPM_TO_RAD_S
        return min(255, round(10 * NO_LOAD_CURRENT * abs(self._omega[k]) / full))

    # -- motor model ----------------------------------------------------------------------------
    def targets(self) -> tuple[int, int]:
        """Motor output targets (signed units, −128..127) from the registers, mode and faults.

        Asked on every physics step (through `wheel_speed_targets`), so the last answer is kept
        with the register values it came from.
        """
        key = (
            self._volt_error, self._timed_out, self.speed1, self.speed2, self.mode,
            self.turn_sign, self._latched_errors, self._powered,
        )  # fmt: skip
        if key != self._targets_key:
            self._targets_key, self._targets_value = key, self._targets()
        return self._targets_value

    def _targets(self) -> tuple[int, int]:
        if self._volt_error or self._timed_out or not self._powered:
            return 0, 0
        s1 = p.signed_speed(self.speed1, self.mode)
        s2 = p.signed_speed(self.speed2, self.mode)
        if self.mode in p.TURN_MODES:
            turn = self.turn_sign * s2
            m1, m2 = (s1 - turn, s1 + turn) if s1 >= 0 else (s1 + turn, s1 - turn)
            # one side past full output: shift both by the excess to keep the difference
            excess = max(m1, m2) - 127
            if excess > 0:
                m1, m2 = m1 - excess, m2 - excess
            deficit = -128 - min(m1, m2)
            if deficit > 0:
                m1, m2 = m1 + deficit, m2 + deficit
            s1, s2 = m1, m2
        out = [max(-128, min(127, s)) for s in (s1, s2)]
        faults = (p.ERR_MOTOR1_SHORT | p.ERR_MOTOR1_TRIP, p.ERR_MOTOR2_SHORT | p.ERR_MOTOR2_TRIP)
        for k, bits in enumerate(faults):
            if self._latched_errors & bits:
                out[k] = 0
        return out[0], out[1]

    def _omega_target(self, k: int) -> float:
        rpm = self.rated_rpm if self.regulator else self.no_load_rpm
        return rpm * RPM_TO_RAD_S * self.output[k] / 127.0

    def _settled(self) -> bool:
        return (
            tuple(self.output) == self.targets()
            and abs(self._omega[0] - self._omega_target(0)) < 1e-9
            and abs(self._omega[1] - self._omega_target(1)) < 1e-9
        )

    def _expiry(self) -> float:
        if not self.timeout_enabled or self._timed_out or not self._powered:
            return math.inf
        return self._last_command + self.serial_timeout

    def _advance(self, t: float) -> None:
        if self._t < t < self._quiet_until:  # what the loop below does in one settled stretch
            w0, w1 = self._quiet_omega
            dt = t - self._t
            self._angle[0] += w0 * dt
            self._angle[1] += w1 * dt  # _omega is already (w0, w1): the regulator sets it
            self._t = t
            self._coasted = True
            return
        if self._t >= t:
            return
        if self._coasted:  # what each quiet step did to the tick, at once (floor is monotone)
            self._tick = max(self._tick, math.floor(self._t / TICK + 1e-9) + 1)
            self._coasted = False
        self._wheels_now = None
        while self._t < t:
            settled = self._settled()
            t_tick = self._tick * TICK
            t_next = min(t, self._expiry()) if settled else min(t, t_tick, self._expiry())
            self._integrate(t_next - self._t)
            self._t = t_next
            if self._t >= self._expiry():
                self._time_out()
            if settled:
                self._tick = max(self._tick, math.floor(self._t / TICK + 1e-9) + 1)
            elif self._t >= t_tick:
                self._ramp()
                self._tick += 1
        if self.regulator and self._settled():
            self._quiet_until = self._expiry()
            self._quiet_omega = (self._omega_target(0), self._omega_target(1))
            self._wheels_now = self._wheel_speeds()

    def _time_out(self) -> None:
        """The serial watchdog fires: outputs and speed registers to stop."""
        self._timed_out = True
        self.timeouts += 1
        self.speed1 = self.speed2 = p.stop_byte(self.mode)
        self.output = [0, 0]
        if self.regulator:
            self._omega = [0.0, 0.0]

    def _ramp(self) -> None:
        for k, target in enumerate(self.targets()):
            step = min(self.accel, abs(target - self.output[k]))
            self.output[k] += step if target > self.output[k] else -step
            if self.regulator:
                self._omega[k] = self._omega_target(k)

    def _integrate(self, dt: float) -> None:
        if dt <= 0:
            return
        for k in (0, 1):
            target = self._omega_target(k)
            if self.regulator:
                self._omega[k] = target
                self._angle[k] += target * dt
            else:
                decay = math.exp(-dt / self.motor_tau)
                w0 = self._omega[k]
                self._angle[k] += target * dt + (w0 - target) * self.motor_tau * (1.0 - decay)
                self._omega[k] = target + (w0 - target) * decay

    def _raw_counts(self, t: float) -> list[int]:
        """Unwrapped floor(motor angle · CPR/2π) of both motors (motor order)."""
        if self.wheels is None:
            angles = list(self._angle)
        else:
            left, right = self.wheels.wheel_angles(t)
            wheel = (right, left) if self.swap else (left, right)
            angles = [-a if inv else a for a, inv in zip(wheel, self.invert, strict=True)]
        scale = self.counts_per_rev / (2.0 * math.pi)
        return [math.floor(a * scale) for a in angles]
