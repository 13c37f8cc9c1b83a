"""What an estimator event must satisfy before any method applies it, and why one is refused.

Every method (DR, SL, NAIVE, CCL, DCL and their -LM variants, and the robots of the deployed
CCL before they encode an upload) asks the same functions, so an event refused by one is
refused by all, counted "rejected" under one of `REASONS`:

- "time": a stamp that is not finite or not representable in the messages (int64 ns, ±292 y);
- "value": a velocity, range or bearing that is NaN/inf;
- "speed": |v| > `V_MAX` or |ω| > `W_MAX` (no ground robot; the prediction would overflow);
- "R": not a finite symmetric 2×2 whose eigenvalues lie in [`R_MIN`, `R_MAX`] (a variance of
  1e-160 is PD on paper but leaves the posterior singular to rounding);
- "range": a measured range ≤ 0 or above `RANGE_MAX`;
- "self": a robot observing itself;
- "jump": a stamp more than `MAX_STEP_S` past the robot's filter time (a bad clock would
  otherwise predict the belief across it and make every later event "late");
- "geometry": the predicted positions coincide, so the bearing is undefined;
- "covariance": the step would leave a non-finite or not positive-definite covariance (checked
  by `ekf.pose_ok` on what a filter is about to hold; the filter keeps its belief).
"""

from __future__ import annotations

import math

import numpy as np

from dcl_hil.estimator.events import Event, OdometryInput, RobotObservation
from dcl_hil.estimator.messages import T_LIMIT_S

REASONS = ("time", "value", "speed", "R", "range", "self", "jump", "geometry", "covariance")

V_MAX = 100.0  # m/s
W_MAX = 100.0  # rad/s
RANGE_MAX = 1e4  # m
R_MIN = 1e-12  # smallest eigenvalue of R: σ = 1 µm or 1 µrad
R_MAX = 1e6  # largest eigenvalue of R
R_ASYMMETRY = 1e-12  # |R01 − R10| allowed
MAX_STEP_S = 86400.0  # s: a day without any event of a robot is a broken clock, not a gap


def finite(*values: float) -> bool:
    return all(map(math.isfinite, values))


def time_fault(t: float) -> str | None:
    return None if math.isfinite(t) and abs(t) < T_LIMIT_S else "time"


def r_fault(R) -> str | None:
    """None for a finite symmetric 2×2 with eigenvalues in [R_MIN, R_MAX], else "R"."""
    if not (isinstance(R, np.ndarray) and R.shape == (2, 2)):  # the usual case skips asarray
        try:
            R = np.asarray(R, dtype=float)
        except (TypeError, ValueError):
            return "R"
        if R.shape != (2, 2):
            return "R"
    (a, b), (c, d) = R.tolist()
    if not abs(b - c) <= R_ASYMMETRY:  # also NaN
        return "R"
    mean, spread = 0.5 * (a + d), math.hypot(0.5 * (a - d), b)
    return None if mean - spread >= R_MIN and mean + spread <= R_MAX else "R"  # NaN fails


def odometry_fault(t: float, v: float, w: float) -> str | None:
    """Why an OdometryInput must be refused, or None (chained comparisons are False on NaN, so
    the usual case is one expression)."""
    if -T_LIMIT_S < t < T_LIMIT_S and -V_MAX <= v <= V_MAX and -W_MAX <= w <= W_MAX:
        return None
    if time_fault(t):
        return "time"
    return "value" if not finite(v, w) else "speed"


def measurement_fault(t: float, range_: float, bearing: float, R) -> str | None:
    """Why a range–bearing measurement (landmark or robot) must be refused, or None."""
    if not -T_LIMIT_S < t < T_LIMIT_S:
        return "time"
    if not (0.0 < range_ <= RANGE_MAX and math.isfinite(bearing)):
        return "value" if not finite(range_, bearing) else "range"
    return r_fault(R)


def event_fault(ev: Event) -> str | None:
    """The checks that need no filter state, for any of the three event types."""
    if isinstance(ev, OdometryInput):
        return odometry_fault(ev.t, ev.v, ev.w)
    if isinstance(ev, RobotObservation) and ev.observer == ev.observed:
        return "self"
    return measurement_fault(ev.t, ev.range, ev.bearing, ev.R)


def step_fault(t: float, filter_t: float) -> str | None:
    """ "jump" when t lies more than MAX_STEP_S past the robot's filter time."""
    return "jump" if t - filter_t > MAX_STEP_S else None


def check_query_time(t: float, filter_t: float) -> None:
    """Refuse an estimate asked for at a time no event may carry: predicted there, the belief
    would not be finite (a NaN, an infinite or a 1e300 s stamp)."""
    if time_fault(t) or step_fault(t, filter_t):
        raise ValueError(
            f"estimate at t = {t!r} s: the filter is at {filter_t:.6g} s and predicts at most "
            f"{MAX_STEP_S:.0f} s ahead, within ±{T_LIMIT_S:.3g} s"
        )


def pollable(t: float, polled: float) -> bool:
    """Whether a method may poll its link at event time t, having last polled at `polled`: not
    at a stamp refused for its time, which would time out exchanges and deliver messages early.
    An accepted event always qualifies (its robot's filter time is at most `polled`)."""
    return time_fault(t) is None and step_fault(t, polled) is None
