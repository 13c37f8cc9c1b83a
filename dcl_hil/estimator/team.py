"""The team-level interface every method implements, and the bookkeeping they share.

A method is built from each robot's initial belief and fed time-ordered events (`events.py`):

    method = create("DCL", initial={1: (x0, P0), 2: (x0, P0)}, t0=0.0, config=cfg)
    for event in events:            # OdometryInput | LandmarkObservation | RobotObservation
        method.process(event)
    x, P = method.estimate(1, t)    # robot 1's pose and 3×3 covariance, predicted to t

`process` validates first (unknown ids, then `validate.event_fault`: times, NaN/inf, R, ranges,
self-observation; then time jumps and events older than the robot's filter time) and counts
every event in `accounting` under exactly one outcome ("rejected" ones under one reason of
`validate.REASONS`). A step that would leave a belief non-finite or not positive definite is
not taken (rejected, "covariance"): no method ever holds such a belief. `estimate` never
changes the filter: it predicts a copy with the held input, so the evaluation grid cannot
change the result.

Filter clock (estimation.md §5.1): each robot keeps its filter time t_f and its current input.
A prediction to t integrates [t_f, t] and sets t_f = t, so no interval is integrated twice.
With `input_mode="hold"` an input that repeats the held one changes nothing and is not
integrated separately (MRCLAM repeats each command ~4 times).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.ekf import Accounting, symmetrize
from dcl_hil.estimator.events import (
    Event,
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.models import predict
from dcl_hil.estimator.validate import (
    check_query_time,
    event_fault,
    measurement_fault,
    odometry_fault,
    step_fault,
)

# Events this much older than the filter time still count as "now" (duplicate stamps, and the
# integer-ns times of DCL messages: at Unix-epoch magnitudes a float64 second has 0.24 µs steps).
TIME_EPS = 1e-6


@dataclass(slots=True)
class InputClock:
    """One robot's filter time and held input."""

    t: float
    v: float = 0.0
    w: float = 0.0

    def copy(self) -> InputClock:
        return InputClock(self.t, self.v, self.w)


def predict_pose(
    x: np.ndarray, P: np.ndarray, clock: InputClock, t: float, config: FilterConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(x, P) predicted from clock.t to t with the held input (a copy; used by `estimate`)."""
    dt = t - clock.t
    if dt <= 0.0:
        return x.copy(), P.copy()
    x_new, P_new, _ = predict(
        x, P, clock.v, clock.w, dt, config.midpoint, config.noise, jacobian=False
    )
    return x_new, P_new


def check_initial(initial: Mapping[int, tuple[np.ndarray, np.ndarray]]) -> dict:
    """Validate {robot: (x0, P0)}: 3-vector and 3×3 symmetric positive-definite covariance."""
    if not initial:
        raise ConfigError("initial", "needs at least one robot")
    out = {}
    for robot, (x0, P0) in initial.items():
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        P0 = np.asarray(P0, dtype=float)
        if x0.shape != (3,) or P0.shape != (3, 3) or not np.all(np.isfinite(P0)):
            raise ConfigError(f"initial[{robot}]", "needs a 3-vector pose and a finite 3×3 P0")
        if not np.all(np.isfinite(x0)) or np.any(np.linalg.eigvalsh(symmetrize(P0)) <= 0):
            raise ConfigError(f"initial[{robot}]", "pose must be finite and P0 positive definite")
        out[int(robot)] = (x0, symmetrize(P0))
    return out


class TeamMethod(ABC):
    """Base of DR, SL, CCL, DCL, CCL-LM, DCL-LM, NAIVE and the Schmidt-CCL oracle."""

    name = ""
    uses_landmarks = False
    uses_robots = False

    def __init__(
        self,
        initial: Mapping[int, tuple[np.ndarray, np.ndarray]],
        t0: float,
        config: FilterConfig | None = None,
        *,
        use_landmarks: bool | None = None,
    ) -> None:
        self.config = config or FilterConfig()
        self.initial = check_initial(initial)
        self.robots = sorted(self.initial)
        self.t0 = float(t0)
        if use_landmarks is not None:
            self.uses_landmarks = bool(use_landmarks)
        self.accounting = Accounting()

    # -- the interface -------------------------------------------------------------------------
    def process(self, event: Event) -> None:
        """Validate, count and apply one event; events must come in time order."""
        if isinstance(event, OdometryInput):
            self._process_odometry(event)
        elif isinstance(event, LandmarkObservation):
            self._process_landmark(event)
        elif isinstance(event, RobotObservation):
            self._process_robot(event)
        else:
            raise TypeError(f"not an estimator event: {event!r}")

    def estimate(self, robot: int, t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Robot's pose and covariance at t (default: its filter time), without changing state.

        A t before the filter time returns the current belief (there is no back-prediction);
        a t no event could carry raises ValueError.
        """
        x, P, clock = self._belief(robot)
        if t is None:
            t = clock.t
        check_query_time(t, clock.t)
        return predict_pose(x, P, clock, t, self.config)

    def filter_time(self, robot: int) -> float:
        """The time robot's belief is at (its last accepted event's)."""
        return self._clock(robot).t

    def comm_stats(self) -> dict[str, float]:
        """Messages and bytes on the inter-robot link (empty for methods that send nothing)."""
        return {}

    # -- what subclasses provide ---------------------------------------------------------------
    @abstractmethod
    def _belief(self, robot: int) -> tuple[np.ndarray, np.ndarray, InputClock]:
        """Current (x, P, clock) of one robot (references, not copies)."""

    @abstractmethod
    def _odometry(self, event: OdometryInput) -> bool:
        """Apply an input; False if the prediction it needs was refused (see `_advance`)."""

    def _landmark(self, event: LandmarkObservation, landmark: np.ndarray) -> None:
        raise NotImplementedError

    def _relative(self, event: RobotObservation) -> None:
        raise NotImplementedError

    # -- shared validation and accounting ------------------------------------------------------
    def _clock(self, robot: int) -> InputClock:
        """The robot's filter clock (subclasses read it directly: `_belief` builds views)."""
        return self._belief(robot)[2]

    def _hosts(self, robot: int) -> bool:
        """Whether this instance holds `robot`'s state (all of `initial` unless split per node)."""
        return robot in self.initial

    def _knows(self, robot: int) -> bool:
        """Whether `robot` may be observed: hosted here, or (per-node DCL) reachable remotely."""
        return robot in self.initial

    def _timing(self, robot: int, t: float) -> str | None:
        """ "late" if t lies before the robot's filter time, "jump" if too far past it."""
        t_f = self._clock(robot).t
        return "late" if t < t_f - TIME_EPS else step_fault(t, t_f)

    def _process_odometry(self, ev: OdometryInput) -> None:
        acc = self.accounting
        acc.count("odometry", "received")
        if not self._hosts(ev.robot):
            acc.count("odometry", "unknown")
            return
        reason = odometry_fault(ev.t, ev.v, ev.w) or self._timing(ev.robot, ev.t)
        if reason not in (None, "late"):
            acc.reject("odometry", reason)
        elif not self._odometry(ev):  # a late input is still adopted (nothing to integrate)
            acc.reject("odometry", "covariance")
        else:
            acc.count("odometry", reason or "fused")

    def _process_landmark(self, ev: LandmarkObservation) -> None:
        acc = self.accounting
        acc.count("landmark", "received")
        allowed = self.config.landmark_robots
        if not self.uses_landmarks or (allowed is not None and ev.robot not in allowed):
            acc.count("landmark", "unused")
            return
        landmark = self.config.landmark_array(ev.landmark)
        if not self._hosts(ev.robot) or landmark is None:
            acc.count("landmark", "unknown")
        elif reason := measurement_fault(ev.t, ev.range, ev.bearing, ev.R) or self._timing(
            ev.robot, ev.t
        ):
            if reason == "late":
                acc.count("landmark", "late")
            else:
                acc.reject("landmark", reason)
        else:
            self._landmark(ev, landmark)

    def _process_robot(self, ev: RobotObservation) -> None:
        acc = self.accounting
        acc.count("robot", "received")
        if not self.uses_robots:
            acc.count("robot", "unused")
        elif not self._hosts(ev.observer) or not self._knows(ev.observed):
            acc.count("robot", "unknown")
        elif reason := event_fault(ev):
            acc.reject("robot", reason)
        else:
            timing = {self._timing(ev.observer, ev.t)}
            if self._hosts(ev.observed):
                timing.add(self._timing(ev.observed, ev.t))
            if "jump" in timing:
                acc.reject("robot", "jump")
            elif "late" in timing:
                acc.count("robot", "late")
            else:
                self._relative(ev)

    def _advance(self, clock: InputClock, ev: OdometryInput, propagate) -> bool:
        """Apply an input under the configured semantics; `propagate(dt, v, w) -> bool` moves
        the belief, or refuses (False: the belief would be unhealthy) and leaves it, and then
        nothing of the input is taken."""
        if self.config.input_mode == "interval":
            held = clock.v, clock.w
            clock.v, clock.w = ev.v, ev.w
            if not self._predict_with(clock, ev.t, propagate):
                clock.v, clock.w = held
                return False
            return True
        if ev.v == clock.v and ev.w == clock.w:
            return True
        if not self._predict_with(clock, ev.t, propagate):
            return False
        clock.v, clock.w = ev.v, ev.w
        return True

    @staticmethod
    def _predict_with(clock: InputClock, t: float, propagate) -> bool:
        """Predict to t with the held input; False (nothing changed) if `propagate` refused."""
        dt = t - clock.t
        if dt > 0.0:
            if not propagate(dt, clock.v, clock.w):
                return False
            clock.t = t
        return True
