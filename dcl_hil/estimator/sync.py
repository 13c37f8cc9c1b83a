"""Time alignment for 6 Hz odometry and 10 Hz lidar (reference §5).

`ApproximateTimeSynchronizer` reproduces ROS 2 message_filters' Python policy exactly
(`ros2/message_filters: src/message_filters/__init__.py`, reference §5.3): per-input dicts keyed
by integer-nanosecond stamps, the arriving message as the pivot, candidates within slop
(inclusive) sorted by distance to the pivot, the first `itertools.product` combination with
spread strictly below slop wins, at most one set per arrival.

`ApproximateEpsilonTime` is the ROS 2 C++ epsilon policy (reference §5.3), for comparison.

`OdometryBuffer` is an out-of-order-safe store of `Odometry` samples answering "input, pose at
time t", with the paper's extrapolation (eq. 10, reference §5.2) beyond the last sample.
"""

from __future__ import annotations

import bisect
import enum
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.messages import to_ns  # the synchronizer's keys, as rclpy Time
from dcl_hil.samples import Odometry


class ApproximateTimeSynchronizer:
    """message_filters.ApproximateTimeSynchronizer without ROS: `add` returns the emitted set.

    `add(i, msg, stamp)` stores msg under `stamp` (seconds) on input i and returns the matched
    tuple (one message per input, in input order) or None. Headerless messages (stamp None) are
    rejected and counted unless `allow_headerless`, in which case they get `now` (the caller's
    clock: nothing here reads a clock). Semantics, including ROS' quirks:
    - an equal stamp on the same input overwrites (and keeps its dict position);
    - the queue keeps `queue_size` stamps per input, evicting the smallest, so a late message
      older than a full queue is evicted at once and can never match;
    - a partner exactly `slop` away passes the candidate filter but never forms a set;
    - output sets are not time-ordered; unmatched messages wait until evicted.
    """

    def __init__(
        self, n_inputs: int, queue_size: int, slop: float, allow_headerless: bool = False
    ) -> None:
        if n_inputs < 1:
            raise ConfigError("sync.n_inputs", f"{n_inputs!r} must be >= 1")
        if queue_size < 1:
            raise ConfigError("sync.queue_size", f"{queue_size!r} must be >= 1")
        if not (math.isfinite(slop) and slop >= 0.0):
            raise ConfigError("sync.slop", f"{slop!r} must be a finite number of seconds >= 0")
        self.queues: list[dict[int, Any]] = [{} for _ in range(n_inputs)]
        self.queue_size = queue_size
        self.slop_ns = to_ns(slop)
        self.allow_headerless = allow_headerless
        self.counts = {
            "added": 0,
            "overwritten": 0,
            "evicted": 0,
            "matched_sets": 0,
            "headerless_rejected": 0,
            "no_candidate": 0,
        }

    def add(
        self, index: int, msg: Any, stamp: float | None, now: float | None = None
    ) -> tuple[Any, ...] | None:
        if stamp is None:
            if not self.allow_headerless or now is None:
                self.counts["headerless_rejected"] += 1
                return None
            stamp = now
        t = to_ns(stamp)
        queue = self.queues[index]
        self.counts["added"] += 1
        self.counts["overwritten"] += t in queue
        queue[t] = msg
        while len(queue) > self.queue_size:
            del queue[min(queue)]
            self.counts["evicted"] += 1
        others = [q for j, q in enumerate(self.queues) if j != index]
        candidates = []
        for q in others:
            near = sorted(
                ((s, abs(s - t)) for s in q if abs(s - t) <= self.slop_ns), key=lambda item: item[1]
            )
            if not near:
                self.counts["no_candidate"] += 1
                return None
            candidates.append([s for s, _ in near])
        for combo in itertools.product(*candidates):
            stamps = list(combo)
            stamps.insert(index, t)
            if max(stamps) - min(stamps) < self.slop_ns and all(
                s in q for q, s in zip(self.queues, stamps, strict=True)
            ):
                out = tuple(q.pop(s) for q, s in zip(self.queues, stamps, strict=True))
                self.counts["matched_sets"] += 1
                return out
        return None

    def pending(self) -> list[list[float]]:
        """Stamps (s) waiting on each input, sorted."""
        return [sorted(s / 1e9 for s in q) for q in self.queues]


class ApproximateEpsilonTime:
    """message_filters' C++ `sync_policies::ApproximateEpsilonTime(queue_size, ε)` (ROS 2).

    Per input a list in *arrival* order (heads are the earliest arrivals, not the oldest
    stamps). While every input has a message: if every head lies within the oldest head + ε
    (inclusive), the heads are emitted and popped; otherwise every head inside that window, the
    oldest included, is dropped, and the loop repeats. `queue_size` is enforced only on an input
    that arrives while some other input is empty. `add` returns every set emitted (maybe none).
    """

    def __init__(self, n_inputs: int, queue_size: int, epsilon: float) -> None:
        if n_inputs < 1 or queue_size < 1:
            raise ConfigError("sync.queue_size", "need n_inputs >= 1 and queue_size >= 1")
        if not (math.isfinite(epsilon) and epsilon >= 0.0):
            raise ConfigError("sync.epsilon", f"{epsilon!r} must be a finite number >= 0")
        self.queues: list[list[tuple[int, Any]]] = [[] for _ in range(n_inputs)]
        self.queue_size = queue_size
        self.epsilon_ns = to_ns(epsilon)
        self.counts = {"added": 0, "evicted": 0, "dropped_unsynced": 0, "matched_sets": 0}

    def add(self, index: int, msg: Any, stamp: float) -> list[tuple[Any, ...]]:
        queue = self.queues[index]
        queue.append((to_ns(stamp), msg))
        self.counts["added"] += 1
        out: list[tuple[Any, ...]] = []
        if not all(self.queues):
            if len(queue) > self.queue_size:
                del queue[0]
                self.counts["evicted"] += 1
            return out
        while all(self.queues):
            heads = [q[0][0] for q in self.queues]
            oldest = min(heads)  # first input wins a tie, as in the C++ fold
            limit = oldest + self.epsilon_ns
            if all(h <= limit for h in heads):
                out.append(tuple(q.pop(0)[1] for q in self.queues))
                self.counts["matched_sets"] += 1
            else:
                for q in self.queues:
                    if q[0][0] <= limit:
                        del q[0]
                        self.counts["dropped_unsynced"] += 1
        return out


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
