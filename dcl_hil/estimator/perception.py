"""One robot's perception on its host: samples → estimator events, with its own belief in step.

`Perception` is what the lockstep runner (`experiment.trial`) and the real-time node
(`node_runtime`) both make of a robot's new samples. Every encoder sample becomes an
`OdometryInput`. On the robot that observes, every scan goes through the front end, and its
detections are associated (`Observer`) against the robot's own belief predicted to the scan's
detection time, giving landmark and robot observations. The belief (the observer's landmark-only
SL in lockstep, the node's own DCL agent in real time) takes this robot's events in stamp order
once every source has passed them: they arrive out of it (an encoder sample latched inside a scan
arrives after that scan's detections), so a `ReorderBuffer` holds them `REORDER_DELAY` seconds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from dcl_hil.estimator.events import Event, OdometryInput
from dcl_hil.estimator.frontend import CylinderDetector
from dcl_hil.estimator.frontend.observer import Observer, Prediction
from dcl_hil.samples import Odometry, Scan

REORDER_DELAY = 0.3  # s an event waits for older ones before the robot's own belief takes it


class ReorderBuffer:
    """Events handed out in stamp order once they are `delay` seconds old."""

    def __init__(self, delay: float) -> None:
        self.delay = delay
        self._pending: list = []

    def push(self, events) -> None:
        self._pending.extend(events)

    def release(self, now: float) -> list:
        """The events stamped at or before `now - delay`, oldest first."""
        pending = sorted(self._pending, key=lambda e: e.t)
        until = now - self.delay
        ready = [e for e in pending if e.t <= until]
        self._pending = pending[len(ready) :]
        return ready


def odometry_event(robot: int, odo: Odometry) -> OdometryInput:
    """An encoder sample as the estimators take it (mean velocities over the interval)."""
    return OdometryInput(robot, odo.t, odo.v, odo.w)


class Perception:
    """Robot `robot`'s samples → events; see the module docstring.

    `belief` (an estimator hosting `robot`: `estimate(robot, t)`, `process(event)`) is fed this
    robot's events in stamp order; without one the events are only returned. `observer` and its
    `detector` turn scans into observations (they need the belief to gate against); without them
    scans are ignored. `on_fused(event)` is called right after the belief has taken each event,
    so a caller can read the belief as it was then. `neighbours(t)` gives the other robots'
    predicted beliefs at a scan's time, which an observer of several robots gates against.
    """

    def __init__(
        self,
        robot: int,
        belief=None,
        observer: Observer | None = None,
        detector: CylinderDetector | None = None,
        *,
        delay: float = REORDER_DELAY,
        on_fused: Callable[[Event], None] | None = None,
        neighbours: Callable[[float], Mapping[int, Prediction]] | None = None,
    ) -> None:
        if observer is not None and (detector is None or belief is None):
            raise ValueError("an observer needs a detector and a belief to gate against")
        self.robot, self.belief = robot, belief
        self.observer, self.detector = observer, detector
        self.on_fused, self.neighbours = on_fused, neighbours
        self._ordered = ReorderBuffer(delay)

    def step(self, odometry: Sequence[Odometry], scans: Sequence[Scan], now: float) -> list[Event]:
        """One host-loop iteration at `now`: the new events (odometry inputs, then each scan's
        observations); the belief has taken every event due by `now` when it returns."""
        events: list[Event] = [odometry_event(self.robot, odo) for odo in odometry]
        if self.belief is None:
            return events
        self._ordered.push(events)
        if self.observer is not None:
            for scan in scans:
                found = self.detector.detect(scan)
                t_det = min((d.t for d in found.detections), default=found.stamp)
                x, P = self.belief.estimate(self.robot, t_det)
                around = self.neighbours(t_det) if self.neighbours is not None else None
                observations = self.observer.events(found, x, P, around)
                events.extend(observations)
                self._ordered.push(observations)
        for event in self._ordered.release(now):
            self.belief.process(event)
            if self.on_fused is not None:
                self.on_fused(event)
        return events
