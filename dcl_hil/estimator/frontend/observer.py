"""The association policy of the robot that carries the lidar: detections → estimator events.

Detections are classified against the known static landmarks first (Mahalanobis gate on the
predicted landmark position from the observer's own pose estimate, `associate`), and a detection
of the robot-cylinder class that matches no landmark is the observed robot — the paper's
convention (one dynamic landmark) — unless it lies within `landmark_exclusion` of a mapped
landmark (a mis-fitted partial view of that landmark). More than one candidate in a scan is
ambiguous and dropped (counted).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping

import numpy as np

from dcl_hil.estimator.events import LandmarkObservation, RobotObservation
from dcl_hil.estimator.frontend.association import Target, associate
from dcl_hil.estimator.frontend.detection import ScanDetections
from dcl_hil.estimator.models import landmark_model


class Observer:
    """Associates one robot's cylinder detections with landmarks and with the other robot.

    `landmarks` maps landmark ids to (x, y); `observed` is the robot carrying the cylinder.
    `landmark_classes` (id → front-end cylinder class) keeps a landmark from being matched by a
    fit of another radius: a partial view at short range fitted with the robot's radius has a
    centre several cm off, and its tiny covariance would pull the pose.
    `estimate(t) -> (x, P)` gives the observer's own pose belief used for the landmark gate.
    """

    def __init__(
        self,
        observer: int,
        observed: int,
        landmarks: Mapping[int, tuple[float, float]],
        *,
        robot_class: str = "robot",
        gate: float = 9.21,
        landmark_exclusion: float = 0.4,
        landmark_classes: Mapping[int, str] | None = None,
    ) -> None:
        self.observer, self.observed = observer, observed
        self.landmarks = {k: np.asarray(v, dtype=float) for k, v in landmarks.items()}
        self.robot_class, self.gate = robot_class, gate
        self.landmark_exclusion = landmark_exclusion
        self.landmark_classes = dict(landmark_classes or {})
        self.counts: Counter[str] = Counter()

    def _near_landmark(self, d, x: np.ndarray) -> bool:
        """A robot-sized cylinder this close to a mapped landmark is that landmark, mis-fitted
        (partial views at short range fit the smaller radius); never robot 2."""
        if not self.landmarks:
            return False
        a = x[2] + d.bearing
        p = x[:2] + d.range * np.array([np.cos(a), np.sin(a)])
        near = min(np.hypot(*(p - q)) for q in self.landmarks.values()) < self.landmark_exclusion
        self.counts["robot_near_landmark"] += int(near)
        return near

    def events(
        self, found: ScanDetections, x: np.ndarray, P: np.ndarray
    ) -> list[LandmarkObservation | RobotObservation]:
        """Events for one scan's detections given the observer's pose belief (x, P)."""
        fusable = [d for d in found.detections if d.fusable]
        self.counts["detections"] += len(found.detections)
        self.counts["not_fusable"] += len(found.detections) - len(fusable)
        targets = []
        for k, position in self.landmarks.items():
            model = landmark_model(x, position)
            if model is not None:
                z_hat, H = model
                cls = self.landmark_classes.get(k)
                targets.append(Target(f"L{k}", np.asarray(z_hat), H @ P @ H.T, cls))
        result = associate(fusable, targets, gate=self.gate)
        self.counts.update({f"landmark_{k}": v for k, v in result.counts.items()})
        out: list[LandmarkObservation | RobotObservation] = [
            LandmarkObservation(self.observer, d.t, int(d.target[1:]), d.range, d.bearing, d.R)
            for d in result.detections
            if d.target is not None
        ]
        self.counts["landmark"] += len(out)
        robots = [
            d
            for d in result.detections
            if d.target is None and d.cls == self.robot_class and not self._near_landmark(d, x)
        ]
        if len(robots) == 1:
            d = robots[0]
            out.append(RobotObservation(self.observer, self.observed, d.t, d.range, d.bearing, d.R))
            self.counts["robot"] += 1
        elif len(robots) > 1:
            self.counts["robot_ambiguous"] += 1
        return out
