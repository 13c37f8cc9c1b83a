"""The PyBullet world: the paper's room, its landmarks and the robots, stepped by the bench's clock.

DIRECT mode only (a GUI without X kills the process), a `GEOM_PLANE` floor (driving physics is twice
as fast as with plane.urdf), and the whole static scene as one triangle mesh (fast ray casts).
Lidar rays are cast in a second, ray-only client (`rays`): the same static mesh and a 32-gon prism
per robot target, moved to the physics pose of its robot at each step with casts; so no lidar pays
Bullet's convex cast of its own robot's cylinder. A call whose rays could reach the floor or a
robot's chassis, wheels or casters (`RobotBody.body_top`) is cast in the physics client instead.
Physics steps at `scenario.physics.rate_hz` (240 Hz by default: 6 Hz encoders fall every 40th step,
10 Hz scans every 24th). Time is the step count times dt, never the wall clock.

The world keeps a short history of every robot's base pose and wheel angles, one entry per physics
step, so a source asked about a time a few steps back (a lidar capsule assembled after its samples
were measured, an encoder latched between steps) answers from the state at that step. Ground truth
is recorded at `physics.ground_truth_hz` (120 Hz, the paper's motion capture) for the whole run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dcl_hil.emulator.bullet import pybullet as p
from dcl_hil.emulator.geometry import static_mesh
from dcl_hil.emulator.rays import RayScene, batch_fractions
from dcl_hil.emulator.robot import ROBOT_MASK, RobotBody
from dcl_hil.scenario import Scenario, Trial

HISTORY_S = 2.0  # how far back sources may ask [s]


def _yaw(q: np.ndarray) -> np.ndarray:
    """Heading of quaternions (…, 4) in (x, y, z, w) order."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _quaternion_terms() -> np.ndarray:
    """M (16, 9) with R.ravel() = I.ravel() + (q ⊗ q).ravel() @ M for a unit quaternion q."""
    m = np.zeros((4, 4, 9))
    x, y, z, w = range(4)
    for k, terms in enumerate(
        [
            [(-2, y, y), (-2, z, z)], [(2, x, y), (-2, z, w)], [(2, x, z), (2, y, w)],
            [(2, x, y), (2, z, w)], [(-2, x, x), (-2, z, z)], [(2, y, z), (-2, x, w)],
            [(2, x, z), (-2, y, w)], [(2, y, z), (2, x, w)], [(-2, x, x), (-2, y, y)],
        ]
    ):  # fmt: skip
        for coef, i, j in terms:
            m[i, j, k] = coef
    return m.reshape(16, 9)


_QUAT_TERMS = _quaternion_terms()
_EYE = np.eye(3).ravel()


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of unit quaternions (n, 4) in (x, y, z, w) order.

    One product of the pairwise terms with a constant matrix (a few numpy calls, not forty):
    every coefficient is ±2 or 0 and each entry sums two terms, so it is exact to the bit the
    entry-by-entry formula (1 − 2(y² + z²), 2(xy − zw), …)."""
    qq = (q[:, :, None] * q[:, None, :]).reshape(-1, 16)
    return (qq @ _QUAT_TERMS + _EYE).reshape(-1, 3, 3)


@dataclass(frozen=True, slots=True)
class Track:
    """A sampled planar trajectory: times and poses (x, y, theta), equal-length arrays."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray

    def every(self, n: int) -> Track:
        """Every n-th sample, starting at the first (120 Hz → 10 Hz is n = 12)."""
        return Track(self.t[::n], self.x[::n], self.y[::n], self.theta[::n])

    def at(self, t: float) -> tuple[float, float, float]:
        """The pose of the sample nearest to `t`."""
        k = int(np.clip(np.searchsorted(self.t, t), 0, len(self.t) - 1))
        if k > 0 and abs(self.t[k - 1] - t) <= abs(self.t[k] - t):
            k -= 1
        return float(self.x[k]), float(self.y[k]), float(self.theta[k])


class GroundTruth:
    """Every robot's base_link pose at the ground-truth rate (120 Hz), plus a down-sampled view."""

    def __init__(self, names: list[str], rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self._t: list[float] = []
        self._rows: dict[str, list[tuple[float, float, float]]] = {n: [] for n in names}

    def record(self, t: float, poses: dict[str, tuple[float, float, float]]) -> None:
        self._t.append(t)
        for name, pose in poses.items():
            self._rows[name].append(pose)

    def track(self, robot: str) -> Track:
        rows = np.array(self._rows[robot], float).reshape(-1, 3)
        return Track(np.array(self._t), rows[:, 0], rows[:, 1], rows[:, 2])

    def downsampled(self, robot: str, rate_hz: float = 10.0) -> Track:
        """The track at `rate_hz` (dividing the recording rate), as the paper's evaluation uses."""
        return self.track(robot).every(self._every(rate_hz))

    def times(self, rate_hz: float = 10.0, start: int = 0) -> list[float]:
        """The times of `downsampled(…, rate_hz)` from its `start`-th sample on, without
        building a track (a trial in progress asks for the new ones often)."""
        n = self._every(rate_hz)
        return self._t[start * n :: n]

    def _every(self, rate_hz: float) -> int:
        n = self.rate_hz / rate_hz
        if abs(n - round(n)) > 1e-9 or n < 1:
            raise ValueError(
                f"rate_hz {rate_hz!r} must divide the ground-truth rate {self.rate_hz:g}"
            )
        return round(n)


class World:
    """The room and robots in one DIRECT client, stepped in fixed steps of `dt`."""

    def __init__(self, scenario: Scenario, trial: Trial) -> None:
        self.scenario = scenario
        self.dt = scenario.physics.dt
        self.steps = 0
        self.client = p.connect(p.DIRECT)
        c = dict(physicsClientId=self.client)
        p.setGravity(0, 0, -9.81, **c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSolverIterations=scenario.physics.solver_iterations,
            deterministicOverlappingPairs=1,
            **c,
        )
        floor = p.createCollisionShape(p.GEOM_PLANE, **c)
        self.floor = p.createMultiBody(0, floor, **c)
        self._mesh = vertices, indices = static_mesh(scenario)
        room = p.createCollisionShape(
            p.GEOM_MESH, vertices=vertices.tolist(), indices=indices.tolist(), **c
        )
        self.room = p.createMultiBody(0, room, **c)
        self.robots: dict[str, RobotBody] = {}
        for i, robot in enumerate(scenario.robots):
            self.robots[robot.name] = RobotBody(
                self.client, robot, trial.initial[robot.name], 4 << i
            )
        n_hist = max(8, round(HISTORY_S / self.dt))
        names = list(self.robots)
        self.history_steps = n_hist
        self._pos_all = np.zeros((n_hist, len(names), 3))  # every robot's, for `cast`
        self._quat_all = np.zeros((n_hist, len(names), 4))
        self._pos = {n: self._pos_all[:, i] for i, n in enumerate(names)}
        self._quat = {n: self._quat_all[:, i] for i, n in enumerate(names)}
        wheels = np.zeros((n_hist, len(names), 2))
        self._wheels = {n: wheels[:, i] for i, n in enumerate(names)}
        # the three as (n_hist, robots · 3|4|2) views: a step's row is written at once
        self._rows = [a.reshape(n_hist, -1) for a in (self._pos_all, self._quat_all, wheels)]
        self.ground_truth = GroundTruth(names, scenario.physics.ground_truth_hz)
        self._gt_every = round(scenario.physics.rate_hz / scenario.physics.ground_truth_hz)
        self._rays: RayScene | None = None  # made at the first cast: most robots have no lidar
        self._bodies = bodies = list(self.robots.values())
        self._carriers = [b for b in bodies if b.target_offset is not None]
        self._others = {b.group: [i for i, o in enumerate(bodies) if o is not b] for b in bodies}
        self._placed_step = -1  # the step the ray client's targets and `_tops` are at
        self._tops = [0.0] * len(bodies)
        self._listeners: list[tuple[Callable[[int], None], int]] = []
        self._next_listen = 1 << 62  # the next step some listener is due at
        self._record()

    # -- time -------------------------------------------------------------------------------
    @property
    def now(self) -> float:
        return self.steps * self.dt

    def add_listener(self, fn: Callable[[int], None], every: int = 1) -> None:
        """`fn(step)` after every `every`-th physics step (sources keep their own state this
        way; `every` < `history_steps` lets one catch up from the history)."""
        self._listeners.append((fn, every))
        self._next_listen = min(self._next_listen, self.steps + every - self.steps % every)

    def step(self) -> float:
        p.stepSimulation(physicsClientId=self.client)
        self.steps += 1
        self._record()
        if self.steps >= self._next_listen:
            for fn, every in self._listeners:
                if self.steps % every == 0:
                    fn(self.steps)
            self._next_listen = min(self.steps + e - self.steps % e for _, e in self._listeners)
        return self.now

    def _record(self) -> None:
        """This step's poses and wheel angles into the history (one row of every robot at once),
        and the ground truth when it is due."""
        k = self.steps % self.history_steps
        bodies = self._bodies
        poses = [body.base_pose() for body in bodies]
        self._rows[0][k] = [c for pos, _ in poses for c in pos]  # (flat lists: the cheapest)
        self._rows[1][k] = [c for _, quat in poses for c in quat]
        self._rows[2][k] = [q for body in bodies for q in body.wheel_angles()]
        if self.steps % self._gt_every == 0:
            gt = {}
            for name, ((px, py, _), (x, y, z, w)) in zip(self.robots, poses, strict=True):
                gt[name] = (px, py, math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
            self.ground_truth.record(self.now, gt)

    # -- state at a past step ---------------------------------------------------------------
    def kept_steps(self) -> tuple[int, int]:
        """(oldest, newest) step still kept in the history: what a past step is clamped to."""
        return max(0, self.steps - self.history_steps + 1), self.steps

    def pose_span(self, robot: str, first: int, last: int) -> tuple[np.ndarray, np.ndarray]:
        """(positions, quaternions) (last - first + 1, ·) of base_link at the kept steps
        first..last (views of the history when it does not wrap)."""
        n = self.history_steps
        a, b = first % n, last % n
        pos, quat = self._pos[robot], self._quat[robot]
        if a <= b:
            return pos[a : b + 1], quat[a : b + 1]
        return np.concatenate([pos[a:], pos[: b + 1]]), np.concatenate([quat[a:], quat[: b + 1]])

    def wheel_span(self, robot: str, first: int, last: int) -> np.ndarray:
        """Joint angles (last - first + 1, 2) [rad] of the kept steps first..last (a view of the
        history when it does not wrap: copy what must outlive the next steps)."""
        n, h = self.history_steps, self._wheels[robot]
        a, b = first % n, last % n
        return h[a : b + 1] if a <= b else np.concatenate([h[a:], h[: b + 1]])

    def pose(self, robot: str) -> tuple[float, float, float]:
        """Current (x, y, theta) of the robot's base_link."""
        k = self.steps % self.history_steps
        pos, quat = self._pos[robot][k], self._quat[robot][k]
        return float(pos[0]), float(pos[1]), float(_yaw(quat))

    # -- sensing ----------------------------------------------------------------------------
    def cast(self, origins: np.ndarray, ends: np.ndarray, exclude_group: int) -> np.ndarray:
        """Hit fraction along each ray (1.0 for a miss), ignoring the robot in `exclude_group`:
        the static mesh and the other robots' targets in the ray client (`rays`), or everything
        in the physics client (`cast_bullet`) if a ray could reach the floor or a robot's
        chassis, wheels or casters (a low mount, a tipped robot)."""
        if not len(origins):
            return np.ones(0)
        self._place()
        lowest = min(origins[:, 2].min(), ends[:, 2].min())
        if lowest <= max([0.0] + [self._tops[i] for i in self._others[exclude_group]]):  # 0: floor
            return self.cast_bullet(origins, ends, exclude_group)
        return self._rays.cast(origins, ends, ROBOT_MASK & ~exclude_group)

    def cast_bullet(self, origins: np.ndarray, ends: np.ndarray, exclude_group: int) -> np.ndarray:
        """`cast` in the physics client against every body but the robot in `exclude_group`
        (Bullet's cylinders, at Bullet's cost)."""
        return batch_fractions(self.client, origins, ends, ROBOT_MASK & ~exclude_group)

    def _place(self) -> None:
        """At the first cast of a step: every robot's highest point but its target (`_tops`),
        and the ray client's targets moved to their PyBullet poses (scalar code: a handful of
        robots costs less than numpy's calls)."""
        if self._rays is None:
            targets = [(b.config.target, b.group) for b in self._carriers]
            self._rays = RayScene(*self._mesh, targets, ROBOT_MASK)
        if self._placed_step == self.steps:
            return
        k = self.steps % self.history_steps
        z, quat = self._pos_all[k, :, 2].tolist(), self._quat_all[k].tolist()
        self._tops = [b.body_top(*a) for b, *a in zip(self.robots.values(), z, quat, strict=True)]
        self._rays.place([b.target_pose() for b in self._carriers])
        self._placed_step = self.steps

    def close(self) -> None:
        if self._rays is not None:
            self._rays.close()
            self._rays = None
        if self.client >= 0:
            p.disconnect(physicsClientId=self.client)
            self.client = -1
