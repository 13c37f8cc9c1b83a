"""The run bag read back with the independent mcap + mcap-ros2-support readers."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from dcl_hil.errors import DclHilError
from dcl_hil.eval.bags import (
    BagExistsError,
    RobotRecord,
    Trajectory,
    map_to_odom,
    pose_topic,
    write_run_bag,
)
from dcl_hil.samples import Scan

N_BEAMS = 400


def _scan(t0: float, seed: int) -> Scan:
    # A CW device: device angle 0 → 2π in measurement order; φ = π − θ_device here (any CCW
    # convention: the bag sorts by angle). Quality in the SDK's HQ convention (6-bit << 2).
    rng = np.random.default_rng(seed)
    theta_dev = np.arange(N_BEAMS) * 2 * np.pi / N_BEAMS
    rng_m = rng.uniform(0.2, 6.0, N_BEAMS)
    rng_m[::7] = 0.0  # no return
    t = t0 + np.arange(N_BEAMS) * 1.25e-4 * 2  # 0.1 s revolution
    return Scan(
        stamp=float(t[-1]),
        angle=np.pi - theta_dev,
        range=rng_m,
        quality=rng.integers(0, 64, N_BEAMS) << 2,
        t=t,
    )


def _traj(t: np.ndarray, offset: float, with_cov: bool = True) -> Trajectory:
    pose = np.column_stack([1 + 0.5 * t + offset, 2 - 0.1 * t, 0.3 * t - 3.0 + offset])
    cov = None
    if with_cov:
        base = np.array([[0.01, 0.002, 0.0005], [0.002, 0.02, 0.0007], [0.0005, 0.0007, 0.003]])
        cov = np.stack([base * (1 + k) for k in range(len(t))])
    return Trajectory(t=t, pose=pose, cov=cov, twist=np.column_stack([0.5 + 0 * t, 0.3 + 0 * t]))


@pytest.fixture
def run_bag(tmp_path):
    records = []
    for r in (1, 2):
        t_odom = 1.0 + np.arange(7) / 6.0
        t_est = 1.05 + np.arange(10) / 10.0
        records.append(
            RobotRecord(
                robot=r,
                scans=[_scan(1.0 + 0.1 * k, 10 * r + k) for k in range(3)] if r == 1 else [],
                odom=_traj(t_odom, 0.0, with_cov=False),
                ground_truth=_traj(1.0 + np.arange(12) / 10.0, 0.01, with_cov=False),
                estimates={
                    m: _traj(t_est, 0.02 * i) for i, m in enumerate(["DCL", "DCL-LM", "CCL"])
                },
                laser_mount=(0.1, 0.0, math.pi) if r == 1 else None,  # robot 2: no lidar
            )
        )
    path = tmp_path / "run"
    counts = write_run_bag(path, records, tf_method="DCL")
    return path, records, counts


def _read(path):
    with open(path / "run.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        msgs = defaultdict(list)
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            msgs[channel.topic].append((message.log_time, decoded, schema.name))
    return header, summary, msgs


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def test_topics_counts_types_and_stamps(run_bag) -> None:
    path, _, counts = run_bag
    header, summary, msgs = _read(path)
    assert header.profile == "ros2"
    assert header.library.startswith("rosbags")
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    expected = {
        "/robot1/scan": 3,
        "/robot1/odom": 7,
        "/robot2/odom": 7,
        "/robot1/ground_truth": 12,
        "/robot2/ground_truth": 12,
        "/robot1/pose/dcl": 10,
        "/robot1/pose/dcl_lm": 10,
        "/robot1/pose/ccl": 10,
        "/robot2/pose/ccl": 10,
        # odom → base_link per odom sample (2 × 7), map → odom at the DCL estimates inside the
        # odometry span [1, 2] s: 1.05 … 1.95 → 10 per robot.
        "/tf": 14 + 20,
        "/tf_static": 1,
    }
    for topic, n in expected.items():
        assert len(msgs[topic]) == n, topic
        assert counts[topic] == n, topic
    types = {t: m[0][2] for t, m in msgs.items() if m}
    assert types["/robot1/scan"] == "sensor_msgs/msg/LaserScan"
    assert types["/robot1/odom"] == types["/robot1/ground_truth"] == "nav_msgs/msg/Odometry"
    assert types["/robot2/pose/dcl_lm"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
    assert types["/tf"] == types["/tf_static"] == "tf2_msgs/msg/TFMessage"
    for topic, items in msgs.items():
        for log_time, msg, _ in items:
            stamps = (
                [tf.header.stamp for tf in msg.transforms] if "tf" in topic else [msg.header.stamp]
            )
            assert all(_ns(s) == log_time for s in stamps), topic
    gt = [lt for lt, *_ in msgs["/robot2/ground_truth"]]
    assert gt == [round((1.0 + k / 10.0) * 1e9) for k in range(12)]
    assert [lt for lt, *_ in msgs["/tf"]] == sorted(lt for lt, *_ in msgs["/tf"])


def test_frames_covariance_and_pose_values(run_bag) -> None:
    path, records, _ = run_bag
    _, _, msgs = _read(path)
    _, odom, _ = msgs["/robot2/odom"][3]
    assert odom.header.frame_id == "robot2/odom"
    assert odom.child_frame_id == "robot2/base_link"
    assert odom.twist.twist.linear.x == pytest.approx(0.5)
    assert odom.twist.twist.angular.z == pytest.approx(0.3)
    _, gt, _ = msgs["/robot1/ground_truth"][0]
    assert (gt.header.frame_id, gt.child_frame_id) == ("map", "robot1/base_link")

    est = records[0].estimates["DCL-LM"]
    _, pose, _ = msgs["/robot1/pose/dcl_lm"][4]
    assert pose.header.frame_id == "map"
    p = pose.pose.pose
    assert (p.position.x, p.position.y, p.position.z) == pytest.approx((*est.pose[4, :2], 0.0))
    q = p.orientation
    assert (q.x, q.y) == (0.0, 0.0)
    assert math.atan2(q.z, q.w) * 2 == pytest.approx(est.pose[4, 2] % (2 * math.pi) - 2 * math.pi)
    c = np.asarray(pose.pose.covariance)
    P = est.cov[4]
    assert c.shape == (36,)
    assert (c[0], c[1], c[6], c[7]) == pytest.approx((P[0, 0], P[0, 1], P[1, 0], P[1, 1]))
    assert (c[5], c[30], c[11], c[31], c[35]) == pytest.approx(
        (P[0, 2], P[2, 0], P[1, 2], P[2, 1], P[2, 2])
    )
    assert c[14] == c[21] == c[28] == 1e6

    _, static, _ = msgs["/tf_static"][0]
    mounts = {(tf.header.frame_id, tf.child_frame_id): tf.transform for tf in static.transforms}
    m1 = mounts[("robot1/base_link", "robot1/laser")]
    assert m1.translation.x == pytest.approx(0.1)
    assert abs(m1.rotation.z) == pytest.approx(1.0)  # yaw π
    assert list(mounts) == [("robot1/base_link", "robot1/laser")]


def test_only_a_robot_with_a_lidar_has_a_scan_topic_and_laser_frame(run_bag, tmp_path) -> None:
    """Robot 2 has no lidar: no empty /robot2/scan channel, no robot2/laser in /tf_static."""
    path, _, counts = run_bag
    _, summary, msgs = _read(path)
    topics = {c.topic for c in summary.channels.values()}
    assert "/robot1/scan" in topics and "/robot2/scan" not in topics
    assert "/robot2/scan" not in counts
    frames = {tf.child_frame_id for _, m, _ in msgs["/tf_static"] for tf in m.transforms}
    assert frames == {"robot1/laser"}
    # no robot with a lidar: no static transform at all; scans without a mount are refused
    rec = RobotRecord(robot=1, ground_truth=_traj(np.array([0.0, 1.0]), 0.0, with_cov=False))
    counts = write_run_bag(tmp_path / "blind", [rec])
    assert "/tf_static" not in counts and counts["/robot1/ground_truth"] == 2
    with pytest.raises(ValueError, match="no laser_mount"):
        write_run_bag(tmp_path / "bad", [RobotRecord(robot=1, scans=[_scan(1.0, 0)])])


def test_map_to_odom_composes_to_the_chosen_estimate(run_bag) -> None:
    path, records, _ = run_bag
    _, _, msgs = _read(path)
    tf = {}
    for _, m, _ in msgs["/tf"]:
        for t in m.transforms:
            tf.setdefault((t.header.frame_id, t.child_frame_id), []).append(t)
    assert set(tf) == {
        ("robot1/odom", "robot1/base_link"),
        ("robot2/odom", "robot2/base_link"),
        ("map", "robot1/odom"),
        ("map", "robot2/odom"),
    }
    rec = records[1]
    mo = tf[("map", "robot2/odom")][0]
    yaw = 2 * math.atan2(mo.transform.rotation.z, mo.transform.rotation.w)
    odom_t = rec.odom.t
    t_est = rec.estimates["DCL"].t[0]
    po = np.array([np.interp(t_est, odom_t, rec.odom.pose[:, i]) for i in range(3)])
    c, s = math.cos(yaw), math.sin(yaw)
    composed = (
        mo.transform.translation.x + c * po[0] - s * po[1],
        mo.transform.translation.y + s * po[0] + c * po[1],
    )
    assert composed == pytest.approx(tuple(rec.estimates["DCL"].pose[0, :2]))
    assert map_to_odom(np.array([1.0, 2.0, 0.5]), np.array([0.0, 0.0, 0.0])) == pytest.approx(
        (1.0, 2.0, 0.5)
    )


def test_scan_is_filled_as_rplidar_ros_does(run_bag) -> None:
    path, records, _ = run_bag
    _, _, msgs = _read(path)
    src = records[0].scans[1]
    log_time, scan, _ = msgs["/robot1/scan"][1]
    assert scan.header.frame_id == "robot1/laser"
    assert log_time == round(src.t[0] * 1e9)  # first measured point
    ranges = np.asarray(scan.ranges)
    assert len(ranges) == N_BEAMS
    # CW device → ascending CCW order; 0 → +inf; stored as float32 exactly.
    expected = np.where(src.range > 0, src.range, np.inf)[::-1].astype(np.float32)
    np.testing.assert_array_equal(ranges, expected)
    assert np.isposinf(ranges).sum() == (src.range == 0).sum() > 0
    np.testing.assert_array_equal(
        np.asarray(scan.intensities),
        (src.quality >> 2)[::-1],  # rplidar_ros: quality >> 2
    )
    assert scan.angle_min == pytest.approx(src.angle.min(), abs=1e-6)
    assert scan.angle_max == pytest.approx(src.angle.max(), abs=1e-6)
    assert scan.angle_increment == pytest.approx(2 * np.pi / N_BEAMS, rel=1e-6)
    assert scan.time_increment == pytest.approx(2.5e-4, rel=1e-5)
    assert scan.scan_time == pytest.approx(0.1, rel=1e-5)
    assert (scan.range_min, scan.range_max) == pytest.approx((0.15, 12.0))


def test_refuses_to_overwrite_and_rejects_negative_stamps(run_bag, tmp_path) -> None:
    path, records, _ = run_bag
    before = (path / "run.mcap").read_bytes()
    with pytest.raises(BagExistsError, match="exists already") as err:
        write_run_bag(path, records)
    assert isinstance(err.value, DclHilError)
    assert (path / "run.mcap").read_bytes() == before
    bad = RobotRecord(robot=1, ground_truth=_traj(np.array([-1.0, 0.0]), 0.0, with_cov=False))
    with pytest.raises(ValueError, match="negative"):
        write_run_bag(tmp_path / "neg", [bad])


def test_pose_topic_names_and_shape_checks() -> None:
    assert pose_topic(3, "DCL-LM") == "/robot3/pose/dcl_lm"
    with pytest.raises(ValueError, match="shape"):
        Trajectory(t=np.zeros(3), pose=np.zeros((3, 2)))


def test_scan_wrapping_at_minus_pi_is_sorted(tmp_path) -> None:
    # The project's driver gives φ = −θ_device wrapped to [−π, π): the revolution wraps mid-scan.
    theta = np.arange(N_BEAMS) * 2 * np.pi / N_BEAMS + 0.001
    phi = (np.pi - theta) % (2 * np.pi) - np.pi
    scan = Scan(stamp=0.1, angle=phi, range=1.0 + theta, quality=np.full(N_BEAMS, 188),
                t=0.1 + np.arange(N_BEAMS) * 2.5e-4)  # fmt: skip
    from dcl_hil.eval.bags import laser_scan

    msg = laser_scan(scan, frame_id="robot1/laser", range_min=0.15, range_max=12.0)
    beams = msg.angle_min + np.arange(N_BEAMS) * msg.angle_increment
    order = np.argsort(phi)
    np.testing.assert_allclose(beams, phi[order], atol=1e-9)
    np.testing.assert_allclose(msg.ranges, (1.0 + theta)[order].astype(np.float32))
    assert msg.angle_min == pytest.approx(-np.pi, abs=0.02)
    assert np.all(msg.intensities == 47)


def test_link_packets_are_recorded_raw(tmp_path) -> None:
    rec = RobotRecord(robot=1, ground_truth=_traj(np.array([0.0, 1.0]), 0.0, with_cov=False))
    packets = [(0.5, 1, 2, bytes(range(40))), (0.7, 2, 1, b"\x01\x02"), (0.9, 1, 2, b"")]
    counts = write_run_bag(tmp_path / "run", [rec, RobotRecord(robot=2)], link_packets=packets)
    assert counts["/link/robot1_to_robot2"] == 2 and counts["/link/robot2_to_robot1"] == 1
    *_, msgs = _read(tmp_path / "run")
    got = msgs["/link/robot1_to_robot2"]
    assert [lt for lt, *_ in got] == [500_000_000, 900_000_000]
    assert bytes(got[0][1].data) == bytes(range(40))
    assert got[0][1].layout.dim[0].label == "robot1->robot2"
    assert got[0][2] == "std_msgs/msg/UInt8MultiArray"
    assert bytes(msgs["/link/robot2_to_robot1"][0][1].data) == b"\x01\x02"
