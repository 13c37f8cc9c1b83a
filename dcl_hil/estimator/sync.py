"""Odometry at any time: the encoder-sample buffer behind the frame bootstrap (reference §5.2).

`OdometryBuffer` is an out-of-order-safe store of `Odometry` samples answering "input, pose at
time t", with the paper's extrapolation (eq. 10) beyond the last sample; `frames.FrameBootstrap`
reads both robots' odometry poses at a detection's time from it.

The paper pairs 10 Hz scans with 6 Hz encoder samples through ROS message_filters'
ApproximateTimeSynchronizer. The estimators here need no pairing, so there is none: every
detection and every encoder sample is an event at its own stamp, events reach the filters in
stamp order (`perception.ReorderBuffer`), and each filter's clock predicts from its time to the
detection's with the input it holds (docs/estimator.md, "Asynchronous sensors"). A synchronizer
emits at most one set per encoder sample, so it would drop 4 of every 10 scans.
"""

from __future__ import annotations

import bisect
import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dcl_hil.errors import ConfigError
from dcl_hil.samples import Odometry


class Extrapolation(enum.Enum):
    """How the input over [t_E, t] is formed past the last encoder sample (reference §5.2).

    PAPER_END: paper eq. 10 as printed, u(t) = u_E + (u_E − u_{E−1})(t − t_E)/Δt_E, held over
    [t_E, t]. PAPER_MEAN: the mean of u_E and u(t). MIDPOINT: samples are interval averages,
    so they are stamped at their interval midpoints and the line through the last two is read at
    the midpoint of [t_E, t] (exact for constant acceleration; removes the Δt_E/2 lag). HOLD: u_E.
    """

    PAPER_END = "paper_end"
    PAPER_MEAN = "paper_mean"
    MIDPOINT = "midpoint"
    HOLD = "hold"


class Insert(enum.Enum):
    """What `OdometryBuffer.add` did with a sample."""

    APPENDED = "appended"
    OUT_OF_ORDER = "out_of_order"  # inserted before the newest: replay from its interval start
    DUPLICATE = "duplicate"  # same stamp as a stored sample: replaced
    TOO_OLD = "too_old"  # older than everything in a full buffer: dropped
    NONFINITE = "nonfinite"  # NaN/inf field or dt <= 0: rejected


@dataclass(frozen=True, slots=True)
class InputSegment:
    """Constant input (v, w) over [t0, t1].

    `interval` is Δt_E of the encoder interval it comes from (for the partial-step Q scaling of
    reference §1.1); `var_factor` multiplies the input noise variance: 1 for a measured interval,
    (1+β)² + β² for an extrapolation u = (1+β)u_E − βu_{E−1}; `extrapolated` marks the latter.
    """

    t0: float
    t1: float
    v: float
    w: float
    interval: float
    var_factor: float = 1.0
    extrapolated: bool = False


def integrate_arc(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Exact unicycle motion at constant (v, w) for dt (negative dt goes back in time)."""
    x, y, th = pose
    if abs(w * dt) < 1e-9:
        c = th + 0.5 * w * dt
        return np.array([x + v * dt * math.cos(c), y + v * dt * math.sin(c), th + w * dt])
    th1 = th + w * dt
    return np.array(
        [
            x + v / w * (math.sin(th1) - math.sin(th)),
            y - v / w * (math.cos(th1) - math.cos(th)),
            th1,
        ]
    )


class OdometryBuffer:
    """Time-sorted odometry samples; out-of-order inserts are placed, reported and counted.

    A sample at t_k carries the mean velocity over (t_k − dt_k, t_k] and the odometry pose at t_k.
    Inside a sampled interval the input is that interval's measurement (exact for piecewise
    constant wheel speeds); past the newest sample it is extrapolated (`Extrapolation`); before
    the oldest it is the oldest sample's, flagged as extrapolated.
    """

    def __init__(
        self, capacity: int = 512, extrapolation: Extrapolation | str = Extrapolation.PAPER_END
    ) -> None:
        if capacity < 2:
            raise ConfigError("odometry_buffer.capacity", f"{capacity!r} must be >= 2")
        try:
            self.extrapolation = Extrapolation(extrapolation)
        except ValueError:
            allowed = [e.value for e in Extrapolation]
            raise ConfigError(
                "odometry_buffer.extrapolation", f"{extrapolation!r}; allowed: {allowed}"
            ) from None
        self.capacity = capacity
        self._t: list[float] = []
        self._samples: list[Odometry] = []
        self.counts = {i.value: 0 for i in Insert}

    def __len__(self) -> int:
        return len(self._t)

    @property
    def samples(self) -> Sequence[Odometry]:
        return tuple(self._samples)

    def add(self, sample: Odometry) -> Insert:
        fields = (sample.t, sample.dt, sample.v, sample.w, sample.x, sample.y, sample.theta)
        if not all(math.isfinite(f) for f in fields) or sample.dt <= 0.0:
            result = Insert.NONFINITE
        else:
            k = bisect.bisect_left(self._t, sample.t)
            if k < len(self._t) and self._t[k] == sample.t:
                self._samples[k] = sample
                result = Insert.DUPLICATE
            elif k == 0 and len(self._t) >= self.capacity:
                result = Insert.TOO_OLD
            else:
                self._t.insert(k, sample.t)
                self._samples.insert(k, sample)
                result = Insert.APPENDED if k == len(self._t) - 1 else Insert.OUT_OF_ORDER
                if len(self._t) > self.capacity:
                    del self._t[0], self._samples[0]
        self.counts[result.value] += 1
        return result

    def _extrapolated(self, t: float) -> InputSegment:
        """Input over [t_E, t] past the newest sample t_E."""
        last = self._samples[-1]
        if len(self._samples) < 2 or self.extrapolation is Extrapolation.HOLD:
            return InputSegment(last.t, t, last.v, last.w, last.dt, 1.0, True)
        prev = self._samples[-2]
        if self.extrapolation is Extrapolation.MIDPOINT:
            m_e, m_p = last.t - 0.5 * last.dt, prev.t - 0.5 * prev.dt
            beta = (0.5 * (last.t + t) - m_e) / (m_e - m_p) if m_e > m_p else 0.0
        else:
            alpha = (t - last.t) / (last.t - prev.t)  # paper eq. 10, Δt_E = t_E − t_{E−1}
            beta = alpha if self.extrapolation is Extrapolation.PAPER_END else 0.5 * alpha
        v = last.v + beta * (last.v - prev.v)
        w = last.w + beta * (last.w - prev.w)
        return InputSegment(last.t, t, v, w, last.dt, (1 + beta) ** 2 + beta**2, True)

    def segments(self, t0: float, t1: float) -> list[InputSegment]:
        """Constant-input pieces covering [t0, t1], cut at sample stamps (empty if no samples)."""
        if not self._t or t1 <= t0:
            return []
        out: list[InputSegment] = []
        first = self._samples[0]
        if t0 < first.t - first.dt:
            end = min(t1, first.t - first.dt)
            out.append(InputSegment(t0, end, first.v, first.w, first.dt, 1.0, True))
            t0 = end
        k = bisect.bisect_right(self._t, t0)
        while t0 < t1 and k < len(self._t):
            s = self._samples[k]
            end = min(t1, s.t)
            if end > t0:
                out.append(InputSegment(t0, end, s.v, s.w, s.dt))
            t0 = end
            k += 1
        if t0 < t1:
            seg = self._extrapolated(t1)
            out.append(InputSegment(t0, t1, seg.v, seg.w, seg.interval, seg.var_factor, True))
        return out

    def velocity_at(self, t: float) -> InputSegment:
        """The input in force at t: the covering sample's, or the extrapolation to t."""
        if not self._t:
            raise LookupError("odometry buffer is empty: no encoder sample received yet")
        k = bisect.bisect_left(self._t, t)
        if k < len(self._t):
            s = self._samples[k]
            start = self._t[k - 1] if k > 0 else s.t - s.dt
            return InputSegment(start, s.t, s.v, s.w, s.dt, 1.0, t < s.t - s.dt)
        return self._extrapolated(t)

    def pose_at(self, t: float) -> np.ndarray:
        """Odometry-frame pose (x, y, θ) at t, integrated exactly from the sample before t."""
        if not self._t:
            raise LookupError("odometry buffer is empty: no encoder sample received yet")
        k = bisect.bisect_left(self._t, t)
        if k < len(self._t) and self._t[k] == t:
            s = self._samples[k]
            return np.array([s.x, s.y, s.theta])
        if k == 0:
            s = self._samples[0]
            return integrate_arc(np.array([s.x, s.y, s.theta]), s.v, s.w, t - s.t)
        base = self._samples[k - 1]
        pose = np.array([base.x, base.y, base.theta])
        seg = self._samples[k] if k < len(self._t) else self._extrapolated(t)
        return integrate_arc(pose, seg.v, seg.w, t - base.t)
