"""A robot's host configured from the scenario: ids, drive geometry, filter settings, initial
beliefs, front end and observer — the same for the lockstep runner (`experiment.trial`) and the
real-time node (`node_runtime`), so both run one robot's host the same way.
"""

from __future__ import annotations

import math

import numpy as np

from dcl_hil.drivers.encoder.emg49 import Emg49Geometry
from dcl_hil.errors import ConfigError
from dcl_hil.estimator.beacons import BeaconLink
from dcl_hil.estimator.events import FilterConfig
from dcl_hil.estimator.frames import BootstrapConfig
from dcl_hil.estimator.frontend import CylinderClass, CylinderDetector, FrontEndConfig
from dcl_hil.estimator.frontend.observer import Observer
from dcl_hil.scenario import Scenario

HOST_RATE_HZ = 100.0  # how often each node's loop services its ports (a driver spin rate)
ROBOT_CLASS = "robot"
LANDMARK_CLASS = "landmark"


def robot_ids(scenario: Scenario) -> dict[str, int]:
    """Scenario robot names → the integer ids the estimators use (1, 2, … in file order)."""
    return {robot.name: k + 1 for k, robot in enumerate(scenario.robots)}


def wheel_geometry(robot) -> Emg49Geometry:
    """The nominal drive geometry a robot's host uses (the world runs the true sizes)."""
    return Emg49Geometry(
        track_width=robot.wheels.track,
        counts_per_rev=robot.encoders.counts_per_rev,
        wheel_diameter=robot.wheels.diameter,
    )


def landmark_map(scenario: Scenario) -> dict[int, tuple[float, float]]:
    return {lm.id: (lm.x, lm.y) for lm in scenario.landmarks}


def filter_config(scenario: Scenario) -> FilterConfig:
    """The estimator settings every method of a run shares: encoder odometry, the map."""
    return FilterConfig(input_mode="interval", landmarks=landmark_map(scenario))


def initial_beliefs(
    scenario: Scenario, trial: int, sigma_xy: float = 0.01, sigma_theta: float = 0.01
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Known initial poses (the paper's motion capture), with a small prior covariance."""
    ids = robot_ids(scenario)
    P0 = np.diag([sigma_xy**2, sigma_xy**2, sigma_theta**2])
    out = {}
    for name, pose in scenario.trials[trial].initial.items():
        out[ids[name]] = (np.array([pose.x, pose.y, pose.theta]), P0.copy())
    return out


INITIAL_FRAMES = ("known", "unknown")
FRAME_ORIGIN_M = 5.0  # own frames: origin uniform in ±this (m) of the room's, heading in [−π, π)
_FRAME_STREAM = 0x0F4A3E5  # keeps the frame draws apart from every other use of a trial's seed


def check_initial_frames(value: str, field: str = "--initial-frames") -> str:
    if value not in INITIAL_FRAMES:
        raise ConfigError(field, f"{value!r} is not one of {list(INITIAL_FRAMES)}")
    return value


def own_frames(scenario: Scenario, seed: int) -> dict[int, np.ndarray]:
    """Each robot's own frame as a pose (x, y, ψ) in the map, drawn from `seed` (a trial's): where
    a robot starts counting when nobody tells it where it is. Known to the scoring only."""
    rng = np.random.default_rng([_FRAME_STREAM, seed])
    out = {}
    for rid in robot_ids(scenario).values():
        x, y = rng.uniform(-FRAME_ORIGIN_M, FRAME_ORIGIN_M, 2)
        out[rid] = np.array([x, y, rng.uniform(-np.pi, np.pi)])
    return out


def in_frame(frame: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """A map pose expressed in `frame` (a pose in the map): frame⁻¹ ∘ pose."""
    c, s = np.cos(frame[2]), np.sin(frame[2])
    d = np.asarray(pose[:2], dtype=float) - frame[:2]
    heading = (pose[2] - frame[2] + np.pi) % (2 * np.pi) - np.pi
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], heading])


def frame_beliefs(
    scenario: Scenario, trial: int, frames: dict[int, np.ndarray]
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """`initial_beliefs` with each robot's pose in its own frame (`own_frames`)."""
    return {
        rid: (in_frame(frames[rid], x0), P0)
        for rid, (x0, P0) in initial_beliefs(scenario, trial).items()
    }


def landmark_classes(scenario: Scenario) -> dict[int, str]:
    """Landmark id → the front-end class of its radius (see `front_end`)."""
    radii = sorted({lm.diameter / 2 for lm in scenario.landmarks})
    name = {r: LANDMARK_CLASS if i == 0 else f"{LANDMARK_CLASS}{i}" for i, r in enumerate(radii)}
    return {lm.id: name[lm.diameter / 2] for lm in scenario.landmarks}


def front_end(scenario: Scenario, mount) -> FrontEndConfig:
    """Cylinder classes from the scenario: the robots' target (the first one's radius) and the
    landmark cylinders."""
    classes = []
    for robot in scenario.robots:
        if robot.target is not None:
            classes.append(CylinderClass(ROBOT_CLASS, robot.target.diameter / 2))
            break
    names = landmark_classes(scenario)
    radii = {names[lm.id]: lm.diameter / 2 for lm in scenario.landmarks}
    classes += [CylinderClass(name, r) for name, r in sorted(radii.items())]
    return FrontEndConfig(
        cylinders=tuple(classes),
        range_min=scenario.lidar.min_range,
        range_max=scenario.lidar.max_range,
        sigma_r=scenario.lidar.range_sigma,
        mount=(mount.x, mount.y, mount.yaw),
    )


def observed_by(scenario: Scenario, robot: int) -> tuple[int, ...]:
    """The robots `robot` can measure: if it carries a lidar, every other robot with a target."""
    ids = robot_ids(scenario)
    config = next(r for r in scenario.robots if ids[r.name] == robot)
    if config.lidar is None:
        return ()
    return tuple(
        ids[r.name] for r in scenario.robots if r.target is not None and ids[r.name] != robot
    )


def observer_for(
    scenario: Scenario, robot: int, use_map: bool = True
) -> tuple[CylinderDetector, Observer] | None:
    """Robot `robot`'s front end and association policy if it observes — it carries a lidar and
    another robot carries a target cylinder — else None. With one such robot (the paper's
    robot 2) the observer takes any robot-class candidate for it; with several it needs the
    neighbours' predictions to tell them apart (`Observer`, fed by `beacon_link`). Without
    `use_map` (a robot in its own frame cannot place the map's landmarks) only robots are
    associated."""
    targets = observed_by(scenario, robot)
    if not targets:
        return None
    config = next(r for r in scenario.robots if robot_ids(scenario)[r.name] == robot)
    observed = targets[0] if len(targets) == 1 else targets
    observer = Observer(
        robot,
        observed,
        landmark_map(scenario) if use_map else {},
        landmark_classes=landmark_classes(scenario),
    )
    return CylinderDetector(front_end(scenario, config.lidar)), observer


def reference_robot(scenario: Scenario) -> int:
    """The robot whose frame a team in unknown frames adopts: the first that observes another
    (it aligns the others), else the first."""
    ids = robot_ids(scenario).values()
    return next((rid for rid in ids if observer_for(scenario, rid) is not None), min(ids))


# Readiness of the frame bootstrap, on the pair's relative pose (`frames.relative_readiness`).
# The paper's process noise lets dead reckoning drift by several degrees over the seconds the
# fixes span, so the 3° / 0.1 m of `BootstrapConfig` are never met on paper-experiment; at
# 15° / 0.5 m the joint updates that follow still linearize, and they take the pair from there.
ALIGN_HEADING_STD_DEG = 15.0
ALIGN_POSITION_STD_M = 0.5
ALIGN_MIN_FIXES = 5


def bootstrap_config(scenario: Scenario) -> BootstrapConfig:
    """The frame bootstrap of a team in unknown frames: the limits above and the observed
    cylinder's place on its robot's base_link (c2)."""
    target = next((r.target for r in scenario.robots if r.target is not None), None)
    return BootstrapConfig(
        min_observations=ALIGN_MIN_FIXES,
        max_heading_std=math.radians(ALIGN_HEADING_STD_DEG),
        max_position_std=ALIGN_POSITION_STD_M,
        offset2=(0.0, 0.0) if target is None else (target.x, target.y),
    )


def observed_robots(scenario: Scenario) -> list[int]:
    """The robots some other robot can measure (carry a target another's lidar sees)."""
    return sorted({j for rid in robot_ids(scenario).values() for j in observed_by(scenario, rid)})


def beacon_link(scenario: Scenario, robot: int, link) -> BeaconLink:
    """`link` as robot `robot`'s `BeaconLink`: its beacons go to every robot that observes it
    among several (a lone observed robot needs none: the paper's pair sends no beacon), and
    the age inflation uses the fastest commanded (|v|, |ω|) of any robot in any trial."""
    ids = robot_ids(scenario).values()
    listeners = [j for j in ids if robot in (seen := observed_by(scenario, j)) and len(seen) > 1]
    segments = [s for trial in scenario.trials for m in trial.motion.values() for s in m]
    speed = max((abs(s.v) for s in segments), default=0.0)
    turn = max((abs(s.w) for s in segments), default=0.0)
    return BeaconLink(link, robot, listeners, speed, turn)
