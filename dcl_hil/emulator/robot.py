"""A differential-drive robot as one PyBullet multibody.

base_link sits at the midpoint of the wheel axle (x forward, y left, z up), so the ground-truth pose
is the axle centre, as the odometry model assumes. Links: 0 left wheel (+y), 1 right wheel, 2/3
front/rear frictionless casters, and 4 the carried cylinder if the robot has one. Wheels are
cylinders rotated Rx(−90°) with joint axis local z, so a positive joint velocity drives the robot
forward (pybullet-notes §7.1). They are built at their *true* radii and track; the estimator uses
the nominal ones.

Every link of robot i is in collision group `group` (a bit of its own), so its lidar can cast with
mask ~group and never see its own body (pybullet-notes §8); masks stay `ROBOT_MASK` (every robot's
bit and the default groups), so everything still collides with everything in PyBullet's default OR
filter mode. Lidars normally cast in the world's ray-only client (`rays`), where the target is the
robot's only part, copied to `target_pose()`; `body_top` says when a ray could reach the rest.
"""

from __future__ import annotations

import math

from dcl_hil.emulator.bullet import pybullet as p
from dcl_hil.scenario import Pose2D, Robot

LEFT, RIGHT, CASTER_FRONT, CASTER_REAR, TARGET = 0, 1, 2, 3, 4  # link indices
GROUND_CLEARANCE = 0.03  # chassis bottom above the floor [m]
CASTER_RADIUS = 0.02
CASTER_GAP = 0.0005  # casters hover so the wheels carry the weight; the chassis rocks ≤ 0.2°
WHEEL_MASS = 0.3
ROBOT_MASK = (4 << 16) - 1  # groups 1, 2 (PyBullet's) and 4 << i for up to 16 robots


class RobotBody:
    """The multibody of one robot and its wheel motors."""

    def __init__(self, client: int, robot: Robot, pose: Pose2D, group: int) -> None:
        self.client, self.config, self.group = client, robot, group
        w = robot.wheels
        self.axle_height = 0.5 * (w.true_radius("left") + w.true_radius("right"))
        tg = robot.target
        # the target's centre in base_link (None without one), its link's origin
        self.target_offset = (
            None
            if tg is None
            else (
                tg.x,
                tg.y,
                GROUND_CLEARANCE + robot.chassis.height + tg.height / 2 - self.axle_height,
            )
        )
        base, links = self._shapes(robot)
        self._box = self._body_box(robot)
        c, s = math.cos(pose.theta / 2), math.sin(pose.theta / 2)
        self.body = p.createMultiBody(
            baseMass=robot.chassis.mass,
            baseCollisionShapeIndex=base,
            basePosition=[pose.x, pose.y, self.axle_height],
            baseOrientation=[0, 0, s, c],
            linkMasses=[m for m, *_ in links],
            linkCollisionShapeIndices=[sh for _, sh, *_ in links],
            linkVisualShapeIndices=[-1] * len(links),
            linkPositions=[pos for _, _, pos, _, _ in links],
            linkOrientations=[q for *_, q, _ in links],
            linkInertialFramePositions=[[0, 0, 0]] * len(links),
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * len(links),
            linkParentIndices=[0] * len(links),
            linkJointTypes=[jt for *_, jt in links],
            linkJointAxis=[[0, 0, 1]] * len(links),
            physicsClientId=client,
        )
        self._dynamics(robot, len(links))
        self._targets: tuple[float, float] | None = None
        self.set_wheel_speeds(0.0, 0.0)

    def _shapes(self, robot: Robot) -> tuple[int, list[tuple]]:
        """The chassis shape and the links: (mass, shape, position, orientation, joint type)."""
        w, ch = robot.wheels, robot.chassis
        r_l, r_r = w.true_radius("left"), w.true_radius("right")
        z_chassis = GROUND_CLEARANCE + ch.height / 2 - self.axle_height
        shape = dict(physicsClientId=self.client)
        base = p.createCollisionShape(
            p.GEOM_BOX,
            halfExtents=[ch.length / 2, ch.width / 2, ch.height / 2],
            collisionFramePosition=[0, 0, z_chassis],
            **shape,
        )
        wheel_l = p.createCollisionShape(p.GEOM_CYLINDER, radius=r_l, height=w.width, **shape)
        wheel_r = p.createCollisionShape(p.GEOM_CYLINDER, radius=r_r, height=w.width, **shape)
        caster = p.createCollisionShape(p.GEOM_SPHERE, radius=CASTER_RADIUS, **shape)
        wheel_rot = p.getQuaternionFromEuler([-math.pi / 2, 0, 0])
        caster_z = CASTER_RADIUS + CASTER_GAP - self.axle_height
        caster_x = ch.length / 2 - CASTER_RADIUS - 0.01
        half_track = w.true_track / 2
        links = [
            (WHEEL_MASS, wheel_l, [0, half_track, 0], wheel_rot, p.JOINT_REVOLUTE),
            (WHEEL_MASS, wheel_r, [0, -half_track, 0], wheel_rot, p.JOINT_REVOLUTE),
            (0.05, caster, [caster_x, 0, caster_z], [0, 0, 0, 1], p.JOINT_FIXED),
            (0.05, caster, [-caster_x, 0, caster_z], [0, 0, 0, 1], p.JOINT_FIXED),
        ]
        if robot.target is not None:
            tg = robot.target
            cyl = p.createCollisionShape(
                p.GEOM_CYLINDER, radius=tg.diameter / 2, height=tg.height, **shape
            )
            links.append((0.2, cyl, list(self.target_offset), [0, 0, 0, 1], p.JOINT_FIXED))
        return base, links

    def _body_box(self, robot: Robot) -> tuple[float, float, float, float]:
        """(half length, half width, bottom, top) in base_link of a box holding every link but
        the target: chassis, wheels and casters."""
        w, ch = robot.wheels, robot.chassis
        r = max(w.true_radius("left"), w.true_radius("right"))
        top = max(GROUND_CLEARANCE + ch.height - self.axle_height, r)
        half_y = max(ch.width / 2, w.true_track / 2 + w.width / 2)
        return max(ch.length / 2, r), half_y, -self.axle_height, top

    def _dynamics(self, robot: Robot, n_links: int) -> None:
        """Wheel traction, frictionless casters, never asleep, every link in `group`."""
        shape = dict(physicsClientId=self.client)
        tr = robot.traction
        for link in (LEFT, RIGHT):
            p.changeDynamics(
                self.body,
                link,
                lateralFriction=tr.lateral_friction,
                rollingFriction=tr.rolling_friction,
                spinningFriction=tr.spinning_friction,
                **shape,
            )
        for link in (CASTER_FRONT, CASTER_REAR):
            p.changeDynamics(
                self.body,
                link,
                lateralFriction=0.0,
                rollingFriction=0.0,
                spinningFriction=0.0,
                **shape,
            )
        # A sleeping body ignores new motor targets; a bench robot must always answer its MD49.
        p.changeDynamics(
            self.body, -1, activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, **shape
        )
        for link in range(-1, n_links):
            p.setCollisionFilterGroupMask(self.body, link, self.group, ROBOT_MASK, **shape)

    def set_wheel_speeds(self, left: float, right: float) -> None:
        """Output-shaft velocity targets [rad/s]; the motors use at most `traction.max_torque`."""
        if self._targets == (left, right):
            return
        self._targets = (left, right)
        torque = self.config.traction.max_torque
        p.setJointMotorControlArray(
            self.body,
            [LEFT, RIGHT],
            p.VELOCITY_CONTROL,
            targetVelocities=[left, right],
            forces=[torque, torque],
            physicsClientId=self.client,
        )

    def wheel_angles(self) -> tuple[float, float]:
        """Unwrapped joint angles (left, right) [rad]."""
        (ql, *_), (qr, *_) = p.getJointStates(self.body, [LEFT, RIGHT], physicsClientId=self.client)
        return ql, qr

    def body_top(self, z: float, quat: tuple[float, float, float, float]) -> float:
        """Highest point of every link but the target with base_link at height z and orientation
        quat (x, y, z, w): a ray above it can meet this robot only at its target."""
        hx, hy, bottom, top = self._box
        x, y, qz, w = quat
        # the box's highest corner, from the world-z row of the rotation
        rx, ry, rz = 2 * (x * qz - y * w), 2 * (y * qz + x * w), 1 - 2 * (x * x + y * y)
        return z + hx * abs(rx) + hy * abs(ry) + max(bottom * rz, top * rz)

    def target_pose(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """World position of the target's centre and its orientation (x, y, z, w)."""
        state = p.getLinkState(self.body, TARGET, physicsClientId=self.client)
        return state[4], state[5]

    def base_pose(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """World position of base_link and its orientation quaternion (x, y, z, w)."""
        return p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
