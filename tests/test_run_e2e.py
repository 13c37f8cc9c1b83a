"""`dcl-hil run` end to end: the paper's experiment through the byte path, all outputs."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from dcl_hil.estimator import METHODS
from dcl_hil.estimator.events import RobotObservation
from dcl_hil.experiment.evaluate import evaluate
from dcl_hil.experiment.trial import record_trial
from dcl_hil.link import PRESETS, LinkConfig
from dcl_hil.scenario import load_scenario

REPO = pathlib.Path(__file__).resolve().parents[1]
TABLE_KEYS = {"rmse_x", "rmse_y", "var_x", "var_y", "max_err_x", "max_err_y", "rmse_pos",
              "rmse_theta", "mean_nees", "nees_in_bounds"}  # fmt: skip


def cli(*args: str, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [sys.executable, "-m", "dcl_hil", *args],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=600, **kw,
    )  # fmt: skip


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    done = cli("run", "--trials", "2", "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    return out, done.stdout, done.stderr


@pytest.fixture(scope="module")
def trial0(paper_trial0):
    return paper_trial0


def test_metrics_complete_for_every_method_and_robot(run_dir):
    out, stdout, _ = run_dir
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["trials"] == 2
    assert set(metrics["methods"]) == set(METHODS)
    for method, per_robot in metrics["methods"].items():
        assert set(per_robot) == {"robot1", "robot2", "team"}, method
        for robot, figures in per_robot.items():
            missing = TABLE_KEYS - set(figures)
            assert not missing, (method, robot, missing)
            assert all(np.isfinite(figures[k]) for k in TABLE_KEYS), (method, robot)
    assert len(metrics["per_trial"]) == 2
    assert "Table I" in stdout and "(0.037)" in stdout  # the paper's DCL robot-1 RMSE X beside ours
    assert (out / "table.md").read_text().count("|") > 50


def test_writing_shows_progress_and_leaves_only_the_output_folder(run_dir):
    out, _, stderr = run_dir
    for name in ("metrics.json", "plots", "run/run.mcap", "tum/"):
        assert f"writing {name}" in stderr, name
    assert "5/5" in stderr  # the second bar: one step per output
    assert [p.name for p in out.parent.iterdir()] == ["out"]  # the staging folder moved in


def test_bag_reads_back_with_independent_readers(run_dir):
    out, *_ = run_dir
    counts: Counter = Counter()
    stamps_ok = True
    with open(out / "run" / "run.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        channels = {c.topic for c in reader.get_summary().channels.values()}
        assert "/robot2/scan" not in channels  # robot 2 has no lidar
        for _, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            header = getattr(decoded, "header", None)
            if header is not None:
                ns = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
                stamps_ok &= ns == message.log_time
    assert stamps_ok
    expected = {"/robot1/scan", "/robot1/odom", "/robot2/odom", "/robot1/ground_truth",
                "/robot2/ground_truth", "/tf", "/tf_static"}  # fmt: skip
    expected |= {f"/robot{r}/pose/{m.lower().replace('-', '_')}" for r in (1, 2) for m in METHODS}
    assert expected <= set(counts), expected - set(counts)
    # 21.6 s at 10 Hz: about 200 scans of robot 1, 216 ground-truth samples per robot.
    assert 180 <= counts["/robot1/scan"] <= 230
    assert counts["/robot1/ground_truth"] == counts["/robot2/ground_truth"] >= 200


def test_plots_and_tum_files_exist(run_dir):
    out, *_ = run_dir
    for name in ("trajectories.png", "errors_robot1.png", "errors_robot2.png", "nees.png"):
        assert (out / name).stat().st_size > 10_000, name
    tum = sorted(p.name for p in (out / "tum").iterdir())
    assert "robot1_gt.tum" in tum and "robot2_dcl.tum" in tum
    rows = [ln for ln in (out / "tum" / "robot1_gt.tum").read_text().splitlines() if ln[0] != "#"]
    assert len(rows) >= 200 and all(len(row.split()) == 8 for row in rows)


def test_existing_output_directory_is_a_config_error(run_dir):
    out, *_ = run_dir
    done = cli("run", "--trials", "1", "--out", str(out))
    assert done.returncode == 2
    assert "--out" in done.stderr and "Traceback" not in done.stderr


def test_unknown_method_is_a_config_error(tmp_path):
    done = cli("run", "--methods", "DCL,EKF-SLAM", "--out", str(tmp_path / "x"))
    assert done.returncode == 2 and "EKF-SLAM" in done.stderr and "Traceback" not in done.stderr


def test_trial_events_come_from_the_byte_path(trial0):
    scenario, record = trial0
    kinds = Counter(type(e).__name__ for e in record.events)
    steps = scenario.protocol.steps
    # 6 Hz encoder polls of both robots over 130 × 0.166 s.
    assert kinds["OdometryInput"] >= 2 * (steps - 3)
    assert kinds["RobotObservation"] >= 10
    assert kinds["LandmarkObservation"] >= 50
    assert record.wire_bytes["robot1/lidar"] > 100_000  # ~21 s of Sensitivity ultra capsules
    times = [e.t for e in record.events]
    assert times == sorted(times)


def test_robot_observations_match_ground_truth(trial0):
    """Most robot-2 detections are within the noise model of the truth: 5 cm (2.5 σ_d) and 3 σ_φ.

    σ_φ is one bearing error per revolution, so a tighter bearing bound (it was 3° = 1.5 σ_φ,
    ≤ 87 % even for a perfect front end) tests the seed's luck rather than the front end."""
    scenario, record = trial0
    bearing_tol = 3 * np.radians(scenario.lidar.angle_sigma_deg)
    tr1, tr2 = record.truth[1], record.truth[2]
    good = 0
    observations = [e for e in record.events if isinstance(e, RobotObservation)]
    for e in observations:
        k = int(np.argmin(np.abs(tr1[:, 0] - e.t)))
        dx, dy = tr2[k, 1] - tr1[k, 1], tr2[k, 2] - tr1[k, 2]
        bearing = np.arctan2(dy, dx) - tr1[k, 3]
        db = (e.bearing - bearing + np.pi) % (2 * np.pi) - np.pi
        good += abs(e.range - np.hypot(dx, dy)) < 0.05 and abs(db) < bearing_tol
    assert good >= 0.8 * len(observations)


def test_perfect_link_dcl_equals_ccl(trial0):
    _, record = trial0
    result = evaluate(record, ["CCL", "DCL"], PRESETS["perfect"])
    for robot in (1, 2):
        x_ccl, P_ccl = result.runs["CCL"].estimates[robot]
        x_dcl, P_dcl = result.runs["DCL"].estimates[robot]
        np.testing.assert_allclose(x_dcl, x_ccl, atol=1e-9)
        np.testing.assert_allclose(P_dcl, P_ccl, atol=1e-9)


def test_lossy_link_counts_and_bounded_dcl(trial0):
    """With loss the link drops messages, DCL fuses fewer observations and stays bounded."""
    _, record = trial0
    lossy = LinkConfig(latency_s=0.05, jitter_s=0.01, loss=0.3)
    perfect = evaluate(record, ["DCL"], PRESETS["perfect"]).runs["DCL"]
    bad = evaluate(record, ["DCL"], lossy, link_seed=3).runs["DCL"]
    assert sum(bad.link["dropped_msgs"].values()) > 0
    assert (
        bad.link["offered_msgs"]
        == bad.link["delivered_msgs"]
        + sum(bad.link["dropped_msgs"].values())
        + bad.link["in_flight_msgs"]
    )
    assert bad.accounting["robot"]["fused"] < perfect.accounting["robot"]["fused"]
    x, _ = bad.estimates[2]
    truth = record.truth[2][:, 1:3]
    assert np.max(np.hypot(*(x[:, :2] - truth).T)) < 1.0


def test_can_encoders_feed_the_same_pipeline():
    """Robot 2's counts over the CAN tick node (MD49 still takes the speed commands)."""
    import dataclasses

    from dcl_hil.estimator import create
    from dcl_hil.eval.replay import replay
    from dcl_hil.node_config import filter_config, initial_beliefs

    scenario = load_scenario("paper-experiment")
    r1, r2 = scenario.robots
    r2 = dataclasses.replace(r2, encoders=dataclasses.replace(r2.encoders, transport="can"))
    scenario = dataclasses.replace(scenario, robots=(r1, r2))
    record = record_trial(scenario, 0, seed=1)
    assert len(record.odometry[2]) >= scenario.protocol.steps - 3  # 6 Hz WHEEL_TICKS
    dr = create("DR", initial_beliefs(scenario, 0), 0.0, filter_config(scenario))
    x, _ = replay(dr, record.events, record.truth[2][:, 0])[2]
    assert np.max(np.hypot(*(x[:, :2] - record.truth[2][:, 1:3]).T)) < 0.3
