"""The association policy of a robot that carries a lidar: detections → estimator events.

Detections are classified against the known static landmarks first (Mahalanobis gate on the
predicted landmark position from the observer's own pose estimate, `associate`); a detection of
the robot-cylinder class that matches no landmark and does not lie within `landmark_exclusion` of
a mapped landmark (a mis-fitted partial view of that landmark) is a robot candidate.

Which robot: with one observable robot, the candidate is that robot — the paper's convention
(one dynamic landmark); more than one candidate in a scan is ambiguous and dropped (counted).
With several, targets look alike, so each candidate is gated (`associate`) against every
neighbour's predicted position, with S = H1 P H1ᵀ + H2 P_j H2ᵀ + R (the two beliefs taken as
independent: the observer has no cross-covariance to them before an exchange). A candidate inside
two gates is ambiguous, one outside every gate is dropped, and a neighbour claimed by two
candidates keeps the closest (all counted under `robot_…`). Neighbours without a prediction are
not candidates.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence

import numpy as np

from dcl_hil.estimator.events import LandmarkObservation, RobotObservation
from dcl_hil.estimator.frontend.association import Target, associate
from dcl_hil.estimator.frontend.detection import ScanDetections
from dcl_hil.estimator.models import landmark_model, relative_model

Prediction = tuple[np.ndarray, np.ndarray]  # a neighbour's (x (3,), P (3×3)) at the scan time


class Observer:
    """Associates one robot's cylinder detections with landmarks and with the other robots.

    `landmarks` maps landmark ids to (x, y); `observed` is the robot carrying the cylinder, or
    the robots (a sequence) whose cylinders this robot may see.
    `landmark_classes` (id → front-end cylinder class) keeps a landmark from being matched by a
    fit of another radius: a partial view at short range fitted with the robot's radius has a
    centre several cm off, and its tiny covariance would pull the pose.
    `estimate(t) -> (x, P)` gives the observer's own pose belief used for the landmark gate.
    """

    def __init__(
        self,
        observer: int,
        observed: int | Sequence[int],
        landmarks: Mapping[int, tuple[float, float]],
        *,
        robot_class: str = "robot",
        gate: float = 9.21,
        landmark_exclusion: float = 0.4,
        landmark_classes: Mapping[int, str] | None = None,
    ) -> None:
        self.observer = observer
        self.observed = (observed,) if isinstance(observed, int) else tuple(observed)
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
        self,
        found: ScanDetections,
        x: np.ndarray,
        P: np.ndarray,
        neighbours: Mapping[int, Prediction] | None = None,
    ) -> list[LandmarkObservation | RobotObservation]:
        """Events for one scan's detections given the observer's pose belief (x, P) and, with
        several observable robots, their predicted beliefs at the scan time."""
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
        if len(self.observed) > 1:
            out += self._which_robot(robots, x, P, neighbours or {})
        elif len(robots) == 1:
            d = robots[0]
            out.append(
                RobotObservation(self.observer, self.observed[0], d.t, d.range, d.bearing, d.R)
            )
            self.counts["robot"] += 1
        elif len(robots) > 1:
            self.counts["robot_ambiguous"] += 1
        return out

    def _which_robot(
        self, candidates: list, x: np.ndarray, P: np.ndarray, neighbours: Mapping[int, Prediction]
    ) -> list[RobotObservation]:
        """Candidates gated against each neighbour's predicted position (module docstring)."""
        if not candidates:
            return []
        targets = []
        for j in self.observed:
            if j not in neighbours:
                continue
            xj, Pj = neighbours[j]
            model = relative_model(x, xj)
            if model is not None:
                z_hat, H1, H2 = model
                S = H1 @ P @ H1.T + H2 @ Pj @ H2.T
                targets.append(Target(f"R{j}", np.asarray(z_hat), S, self.robot_class))
        result = associate(candidates, targets, gate=self.gate)
        for k in ("gated_out", "ambiguous", "duplicate"):
            self.counts[f"robot_{k}"] += result.counts[k]
        out = [
            RobotObservation(self.observer, int(d.target[1:]), d.t, d.range, d.bearing, d.R)
            for d in result.detections
            if d.target is not None
        ]
        self.counts["robot"] += len(out)
        return out
