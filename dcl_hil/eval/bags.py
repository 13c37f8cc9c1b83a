"""A run as a ROS 2 bag (MCAP, rosbag2 layout) written with `rosbags`, no ROS installation needed.

Topics and frames follow ros-outputs.md §5 and REP 105 (one shared `map`, per-robot `robotN/odom`,
`robotN/base_link`, and `robotN/laser` for a robot that has a lidar):

    /robotN/scan            sensor_msgs/msg/LaserScan        robotN/laser (robots with a lidar)
    /robotN/odom            nav_msgs/msg/Odometry            robotN/odom → robotN/base_link
    /robotN/pose/<method>   geometry_msgs/msg/PoseWithCovarianceStamped   map
    /robotN/ground_truth    nav_msgs/msg/Odometry            map → robotN/base_link
    /tf                     tf2_msgs/msg/TFMessage           odom → base_link; map → odom (1 method)
    /tf_static              tf2_msgs/msg/TFMessage           base_link → laser (transient local)
    /link/robotS_to_robotD  std_msgs/msg/UInt8MultiArray     raw inter-robot payloads (optional)

<method> is the method name in lower case with '-' → '_' (ROS names allow no '-'): DCL-LM →
/robot1/pose/dcl_lm. Stamps are integer nanoseconds of the run clock, and every message's bag log
time equals its header stamp. `path` is the rosbag2 directory; the MCAP file is
`<path>/<path name>.mcap` (rosbags' layout), next to `metadata.yaml`.

Covariances (REP 103 layout, row-major 6×6 over x, y, z, rot x, rot y, rot z): the planar (x, y, θ)
block goes to indices (0, 1, 5); the unused z, roll, pitch diagonals get 1e6 ("unknown", never 0).
A pose given without covariance has zeros in the planar block.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime as _QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from dcl_hil.errors import DclHilError
from dcl_hil.estimator.messages import to_ns
from dcl_hil.eval.errors import OutputExistsError
from dcl_hil.eval.trajectory import Trajectory
from dcl_hil.samples import Scan

__all__ = ["BagExistsError", "RobotRecord", "RunBagWriter", "Trajectory", "write_run_bag"]

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
UNKNOWN_VARIANCE = 1e6
_PLANAR = np.array([0, 1, 5])
_UNKNOWN6 = np.diag([0.0, 0.0, UNKNOWN_VARIANCE, UNKNOWN_VARIANCE, UNKNOWN_VARIANCE, 0.0])
_INFINITE = _QosTime(sec=2147483647, nsec=4294967295)
TF_STATIC_QOS = Qos(
    history=QosHistory.KEEP_LAST,
    depth=1,
    reliability=QosReliability.RELIABLE,
    durability=QosDurability.TRANSIENT_LOCAL,
    deadline=_INFINITE,
    lifespan=_INFINITE,
    liveliness=QosLiveliness.AUTOMATIC,
    liveliness_lease_duration=_INFINITE,
    avoid_ros_namespace_conventions=False,
)

_T = TYPESTORE.types
Time = _T["builtin_interfaces/msg/Time"]
Header = _T["std_msgs/msg/Header"]
Point = _T["geometry_msgs/msg/Point"]
Quaternion = _T["geometry_msgs/msg/Quaternion"]
Pose = _T["geometry_msgs/msg/Pose"]
PoseWithCovariance = _T["geometry_msgs/msg/PoseWithCovariance"]
PoseWithCovarianceStamped = _T["geometry_msgs/msg/PoseWithCovarianceStamped"]
Vector3 = _T["geometry_msgs/msg/Vector3"]
Twist = _T["geometry_msgs/msg/Twist"]
TwistWithCovariance = _T["geometry_msgs/msg/TwistWithCovariance"]
Transform = _T["geometry_msgs/msg/Transform"]
TransformStamped = _T["geometry_msgs/msg/TransformStamped"]
TFMessage = _T["tf2_msgs/msg/TFMessage"]
Odometry = _T["nav_msgs/msg/Odometry"]
LaserScan = _T["sensor_msgs/msg/LaserScan"]
UInt8MultiArray = _T["std_msgs/msg/UInt8MultiArray"]
MultiArrayLayout = _T["std_msgs/msg/MultiArrayLayout"]
MultiArrayDimension = _T["std_msgs/msg/MultiArrayDimension"]


class BagExistsError(OutputExistsError):
    """The output bag exists already: bags are never overwritten."""


@dataclass(frozen=True)
class RobotRecord:
    """Everything recorded for one robot; `estimates` maps method name → trajectory in `map`,
    `odom` is the encoder dead reckoning in robotN/odom, `laser_mount` the base_link → laser
    (x, y, yaw) transform, None for a robot without a lidar (no scan topic, no laser frame)."""

    robot: int
    scans: Sequence[Scan] = ()
    odom: Trajectory | None = None
    ground_truth: Trajectory | None = None
    estimates: Mapping[str, Trajectory] = field(default_factory=dict)
    laser_mount: tuple[float, float, float] | None = None


def pose_topic(robot: int, method: str) -> str:
    return f"/robot{robot}/pose/{method.lower().replace('-', '_')}"


def link_topic(src: int, dst: int) -> str:
    return f"/link/robot{src}_to_robot{dst}"


def frames(robot: int) -> dict[str, str]:
    return {k: f"robot{robot}/{k}" for k in ("odom", "base_link", "laser")}


def stamp_ns(t: float) -> int:
    """A ROS stamp in nanoseconds: the messages' `to_ns`, refusing negative times as well."""
    ns = to_ns(t)
    if ns < 0:
        raise ValueError(f"ROS stamps cannot be negative, got t = {t!r} s")
    return ns


def _header(ns: int, frame_id: str) -> Any:
    return Header(
        stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id
    )


def _quat(theta: float) -> Any:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def covariance6(cov3: np.ndarray | None) -> np.ndarray:
    """REP 103 6×6 row-major float64[36] from a planar (x, y, θ) 3×3 covariance."""
    c = _UNKNOWN6.copy()
    if cov3 is not None:
        c[_PLANAR[:, None], _PLANAR] = cov3  # one indexing, not np.ix_'s per message
    return c.reshape(36)


def _pose_cov(pose: np.ndarray, cov3: np.ndarray | None) -> Any:
    x, y, th = (float(v) for v in pose)
    return PoseWithCovariance(
        pose=Pose(position=Point(x=x, y=y, z=0.0), orientation=_quat(th)),
        covariance=covariance6(cov3),
    )


def _transform(ns: int, parent: str, child: str, x: float, y: float, yaw: float) -> Any:
    return TransformStamped(
        header=_header(ns, parent),
        child_frame_id=child,
        transform=Transform(translation=Vector3(x=x, y=y, z=0.0), rotation=_quat(yaw)),
    )


def laser_scan(scan: Scan, *, frame_id: str, range_min: float, range_max: float) -> Any:
    """LaserScan filled as rplidar_ros does (angle_compensate off), from a `Scan`.

    Points are put in increasing CCW angle (rplidar_ros reverses the CW device order the same
    way), angle_min/max are the first/last angles and angle_increment = (max − min)/(N − 1): the
    real, slightly uneven spacing is approximated as uniform, as rplidar_ros does. A range of 0
    (no return) becomes +inf (REP 117). Intensities are `Scan.quality >> 2`: the driver keeps the
    SDK's HQ quality convention (6-bit quality << 2), and rplidar_ros publishes quality >> 2.
    The stamp is the first measured point's time (REP: first ray; rplidar_ros ROS 1 stamps just
    before the grab), time_increment = measured span/(N − 1) and scan_time = the revolution
    period from `Scan.frequency_hz` (both non-zero, so de-skewing consumers work).

    One documented difference: angles are `Scan.angle` as the driver gives them (REP 103, device
    0° along +x of robotN/laser, i.e. φ = −θ_device), whereas rplidar_ros publishes
    φ = π − θ_device (device 0° along −x). The base_link → laser mount in /tf_static must be
    given for the driver's convention.
    """
    n = len(scan.angle)
    order = np.argsort(scan.angle, kind="stable")
    a = np.asarray(scan.angle, dtype=float)[order]
    r = np.asarray(scan.range, dtype=float)[order]
    t0 = float(np.min(scan.t)) if n else scan.stamp
    span = float(np.max(scan.t)) - t0 if n else 0.0
    freq = scan.frequency_hz
    return LaserScan(
        header=_header(stamp_ns(t0), frame_id),
        angle_min=float(a[0]) if n else 0.0,
        angle_max=float(a[-1]) if n else 0.0,
        angle_increment=float(a[-1] - a[0]) / (n - 1) if n > 1 else 0.0,
        time_increment=span / (n - 1) if n > 1 else 0.0,
        scan_time=1.0 / freq if freq > 0 else 0.0,
        range_min=range_min,
        range_max=range_max,
        ranges=np.where(r > 0.0, r, np.inf).astype(np.float32),
        intensities=(np.asarray(scan.quality, dtype=np.int64)[order] >> 2).astype(np.float32),
    )


def map_to_odom(pose_map: np.ndarray, pose_odom: np.ndarray) -> tuple[float, float, float]:
    """The map → odom transform that makes map → odom → base_link equal the map-frame estimate."""
    th = float(pose_map[2] - pose_odom[2])
    c, s = math.cos(th), math.sin(th)
    x = float(pose_map[0] - (c * pose_odom[0] - s * pose_odom[1]))
    y = float(pose_map[1] - (s * pose_odom[0] + c * pose_odom[1]))
    return x, y, math.atan2(s, c)


class RunBagWriter:
    """Streaming writer: every connection is added on open; `/tf_static` (one base_link → laser
    per robot in `laser_mounts`, the robots with a lidar) is written with the stamp of the first
    message. Use as a context manager.
    With `record_link`, one /link topic per ordered robot pair carries the raw payloads
    (log time = send time), so the inter-robot traffic can be replayed or plotted."""

    def __init__(
        self,
        path: str | Path,
        robots: Sequence[int],
        methods: Sequence[str],
        *,
        laser_mounts: Mapping[int, tuple[float, float, float]] | None = None,
        range_min: float = 0.15,
        range_max: float = 12.0,
        record_link: bool = False,
    ) -> None:
        self.path = Path(path)
        self.record_link = record_link
        self.robots = tuple(robots)
        self.methods = tuple(methods)
        self.laser_mounts = dict(laser_mounts or {})
        if set(self.laser_mounts) - set(self.robots):
            raise ValueError(f"laser mounts {sorted(self.laser_mounts)} for robots not in {robots}")
        self.range_min, self.range_max = range_min, range_max
        self.counts: dict[str, int] = {}
        self._writer: Writer | None = None
        self._conn: dict[str, Any] = {}
        self._static_written = False

    def __enter__(self) -> RunBagWriter:
        if self.path.exists():
            raise BagExistsError(f"{self.path}: exists already; bags are never overwritten")
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        for r in self.robots:
            if r in self.laser_mounts:
                self._add(f"/robot{r}/scan", LaserScan)
            self._add(f"/robot{r}/odom", Odometry)
            self._add(f"/robot{r}/ground_truth", Odometry)
            for m in self.methods:
                self._add(pose_topic(r, m), PoseWithCovarianceStamped)
        self._add("/tf", TFMessage)
        if self.laser_mounts:
            self._add("/tf_static", TFMessage, qos=(TF_STATIC_QOS,))
        else:
            self._static_written = True  # no static transform to publish
        if self.record_link:
            for s in self.robots:
                for d in self.robots:
                    if s != d:
                        self._add(link_topic(s, d), UInt8MultiArray)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _add(self, topic: str, cls: type, qos: Sequence[Qos] = ()) -> None:
        self._conn[topic] = self._writer.add_connection(  # type: ignore[union-attr]
            topic, cls.__msgtype__, typestore=TYPESTORE, offered_qos_profiles=qos
        )
        self.counts[topic] = 0

    def _write(self, topic: str, ns: int, msg: Any) -> None:
        if self._writer is None:
            raise DclHilError(f"{self.path}: bag is not open (use RunBagWriter as `with`)")
        if not self._static_written and topic != "/tf_static":
            self._static_written = True
            self._write("/tf_static", ns, TFMessage(transforms=[
                _transform(ns, frames(r)["base_link"], frames(r)["laser"], *mount)
                for r, mount in sorted(self.laser_mounts.items())
            ]))  # fmt: skip
        if topic not in self._conn:
            raise KeyError(f"topic {topic!r} was not declared; known: {sorted(self._conn)}")
        self._writer.write(self._conn[topic], ns, TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
        self.counts[topic] += 1

    def scan(self, robot: int, scan: Scan) -> None:
        msg = laser_scan(
            scan,
            frame_id=frames(robot)["laser"],
            range_min=self.range_min,
            range_max=self.range_max,
        )
        stamp = msg.header.stamp
        self._write(f"/robot{robot}/scan", stamp.sec * 1_000_000_000 + stamp.nanosec, msg)

    def _odometry(self, ns: int, parent: str, child: str, pose, cov, twist) -> Any:
        v, w = (0.0, 0.0) if twist is None else (float(twist[0]), float(twist[1]))
        return Odometry(
            header=_header(ns, parent),
            child_frame_id=child,
            pose=_pose_cov(pose, cov),
            twist=TwistWithCovariance(
                twist=Twist(linear=Vector3(x=v, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=w)),
                covariance=covariance6(None),
            ),
        )

    def odom(
        self,
        robot: int,
        t: float,
        pose: np.ndarray,
        cov: np.ndarray | None = None,
        twist: np.ndarray | None = None,
    ) -> None:
        """Encoder odometry in robotN/odom, plus its /tf odom → base_link."""
        ns, f = stamp_ns(t), frames(robot)
        self._write(
            f"/robot{robot}/odom",
            ns,
            self._odometry(ns, f["odom"], f["base_link"], pose, cov, twist),
        )
        tf = _transform(ns, f["odom"], f["base_link"], *(float(v) for v in pose))
        self._write("/tf", ns, TFMessage(transforms=[tf]))

    def ground_truth(
        self, robot: int, t: float, pose: np.ndarray, twist: np.ndarray | None = None
    ) -> None:
        ns = stamp_ns(t)
        msg = self._odometry(ns, "map", frames(robot)["base_link"], pose, None, twist)
        self._write(f"/robot{robot}/ground_truth", ns, msg)

    def pose(self, robot: int, method: str, t: float, pose: np.ndarray, cov: np.ndarray) -> None:
        ns = stamp_ns(t)
        msg = PoseWithCovarianceStamped(header=_header(ns, "map"), pose=_pose_cov(pose, cov))
        self._write(pose_topic(robot, method), ns, msg)

    def link_packet(self, t: float, src: int, dst: int, payload: bytes) -> None:
        """A raw inter-robot payload as sent at t (needs `record_link=True`)."""
        n = len(payload)
        dim = MultiArrayDimension(label=f"robot{src}->robot{dst}", size=n, stride=n)
        msg = UInt8MultiArray(
            layout=MultiArrayLayout(dim=[dim], data_offset=0),
            data=np.frombuffer(bytes(payload), dtype=np.uint8),
        )
        self._write(link_topic(src, dst), stamp_ns(t), msg)

    def map_odom(self, robot: int, t: float, pose_map: np.ndarray, pose_odom: np.ndarray) -> None:
        """/tf map → robotN/odom from one estimator's map pose and the odometry pose at t."""
        ns, f = stamp_ns(t), frames(robot)
        tf = _transform(ns, "map", f["odom"], *map_to_odom(pose_map, pose_odom))
        self._write("/tf", ns, TFMessage(transforms=[tf]))


def _interp_pose(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    th = np.unwrap(traj.pose[:, 2])
    return np.column_stack([np.interp(t, traj.t, traj.pose[:, i]) for i in (0, 1)] + [
        np.interp(t, traj.t, th)
    ])  # fmt: skip


def write_run_bag(
    path: str | Path,
    records: Sequence[RobotRecord],
    *,
    tf_method: str | None = "DCL",
    range_min: float = 0.15,
    range_max: float = 12.0,
    link_packets: Sequence[tuple[float, int, int, bytes]] | None = None,
) -> dict[str, int]:
    """Write a whole run in stamp order; return the message count per topic.

    `link_packets` (send time, src, dst, payload), if given, go on the /link topics.

    `tf_method` is the one estimator whose map → odom goes on /tf (a frame has one parent); it is
    computed at that method's estimate times lying within the odometry's time span, with the
    odometry pose interpolated there (heading through the unwrapped angle).
    """
    methods = sorted({m for rec in records for m in rec.estimates})
    events: list[tuple[int, int, int, Any, tuple]] = []  # (ns, kind, seq, fn, args)

    def add(t: float, kind: int, fn: Any, *args: Any) -> None:
        events.append((stamp_ns(t), kind, len(events), fn, args))

    with RunBagWriter(
        path,
        [rec.robot for rec in records],
        methods,
        laser_mounts={r.robot: r.laser_mount for r in records if r.laser_mount is not None},
        range_min=range_min,
        range_max=range_max,
        record_link=link_packets is not None,
    ) as bag:
        for t, src, dst, payload in link_packets or ():
            add(t, 5, bag.link_packet, t, src, dst, payload)
        for rec in records:
            r = rec.robot
            if rec.scans and rec.laser_mount is None:
                raise ValueError(f"robot {r} has scans but no laser_mount (no lidar)")
            for s in rec.scans:
                add(float(np.min(s.t)) if len(s.t) else s.stamp, 0, bag.scan, r, s)
            if rec.ground_truth is not None:
                g = rec.ground_truth
                for k in range(len(g.t)):
                    tw = None if g.twist is None else g.twist[k]
                    add(g.t[k], 1, bag.ground_truth, r, g.t[k], g.pose[k], tw)
            if rec.odom is not None:
                o = rec.odom
                for k in range(len(o.t)):
                    cov = None if o.cov is None else o.cov[k]
                    tw = None if o.twist is None else o.twist[k]
                    add(o.t[k], 2, bag.odom, r, o.t[k], o.pose[k], cov, tw)
            for m, e in rec.estimates.items():
                for k in range(len(e.t)):
                    cov = None if e.cov is None else e.cov[k]
                    add(e.t[k], 3, bag.pose, r, m, e.t[k], e.pose[k], cov)
                if m == tf_method and rec.odom is not None and len(rec.odom.t):
                    inside = (e.t >= rec.odom.t[0]) & (e.t <= rec.odom.t[-1])
                    for tk, pm, po in zip(
                        e.t[inside],
                        e.pose[inside],
                        _interp_pose(rec.odom, e.t[inside]),
                        strict=True,
                    ):
                        add(tk, 4, bag.map_odom, r, tk, pm, po)
        events.sort(key=lambda ev: ev[:3])
        for *_, fn, args in events:
            fn(*args)
    return dict(bag.counts)
