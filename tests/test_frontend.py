"""LiDAR front end on analytic scans: geometry, ABD, fits, detection rate and accuracy vs range,
near-wall failures, occlusion, covariance, association (reference §6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.frontend import (
    CylinderClass,
    CylinderDetector,
    DetectionStatus,
    FrontEndConfig,
    Target,
    associate,
)
from dcl_hil.estimator.frontend.abd import abd_threshold, segment
from dcl_hil.estimator.frontend.circle import (
    fit_known_radius,
    fit_taubin,
    inscribed_angle_stats,
    line_rms,
)
from dcl_hil.estimator.frontend.points import scan_points
from dcl_hil.samples import Scan
from tests.synthetic_scans import Floorplan, synthetic_scan

STEP_BOOST = math.radians(360.0 / 787)  # 8 k samples/s at 10 Hz (reference rplidar §2)
STEP_EXPRESS = math.radians(360.0 / 394)  # 4 k samples/s
ROBOT_R = 0.06


def test_points_are_rep103_sorted_and_invalid_dropped():
    angle = np.radians([90.0, 45.0, 0.0, -45.0, -90.0, 180.0])  # clockwise order, as measured
    rng = np.array([1.0, 0.0, 2.0, np.nan, 50.0, np.inf])
    scan = Scan(stamp=1.0, angle=angle, range=rng, quality=np.zeros(6), t=np.arange(6.0))
    pts = scan_points(scan, 0.15, 12.0)
    assert np.allclose(pts.angle, np.radians([0.0, 90.0]))
    assert np.allclose(pts.x, [2.0, 0.0]) and np.allclose(pts.y, [0.0, 1.0])
    assert np.allclose(pts.t, [2.0, 0.0])  # per-point times follow their beams
    assert pts.adjacent.tolist() == [False]  # the dropped 45° beam sits between them
    assert pts.n_beams - len(pts) == 4


def test_a_beam_at_exactly_pi_takes_the_estimator_wide_wrap_and_sorts_last():
    angle = np.array([-np.pi, 0.0, -np.pi / 2])  # models.wrap_array: (−π, π], so −π → +π
    scan = Scan(stamp=0.0, angle=angle, range=np.ones(3), quality=np.zeros(3), t=np.zeros(3))
    pts = scan_points(scan, 0.15, 12.0)
    assert pts.angle.tolist() == [-np.pi / 2, 0.0, np.pi]
    assert np.allclose(pts.x, [0.0, 1.0, -1.0]) and pts.seam_adjacent


@pytest.mark.parametrize(
    ("step_deg", "expected_cm"), [(0.45, (7.7, 17.2, 31.4)), (0.9, (12.9, 32.8, 62.6))]
)
def test_abd_threshold_matches_reference_table(step_deg, expected_cm):
    d = abd_threshold(np.array([1.0, 3.0, 6.0]), math.radians(step_deg), math.radians(10), 0.01)
    assert np.allclose(d * 100, expected_cm, atol=0.06)


def test_abd_printed_paper_formula_would_never_split():
    """The corrected eq. 9 splits a 20 cm gap at 1 m; the printed one (≈1.05·r) would not."""
    lam, dphi = math.radians(10), math.radians(0.45)
    printed = 1.0 * math.sin(lam) / math.sin(lam - dphi) + 0.03
    assert printed > 1.0 > 0.2 > abd_threshold(np.array([1.0]), dphi, lam, 0.01)[0]


def test_segments_join_across_the_seam_and_break_at_dropouts():
    rng = np.random.default_rng(0)
    world = Floorplan.room(6.0, 7.0)
    scan = synthetic_scan(world, (3.0, 3.5, 0.0), rng, sigma_r=0.005)
    seg = segment(scan_points(scan, 0.15, 12.0), math.radians(10), 0.01)
    assert len(seg.start) == 1 and seg.length[0] == 787  # one closed ring, seam joined
    # blank 3 beams on the wall straight behind (angle ±π: the seam itself)
    behind = np.argsort(np.abs(np.abs(scan.angle) - math.pi))[:3]
    rng_cut = scan.range.copy()
    rng_cut[behind] = 0.0
    cut = Scan(scan.stamp, scan.angle, rng_cut, scan.quality, scan.t)
    seg = segment(scan_points(cut, 0.15, 12.0), math.radians(10), 0.01)
    assert len(seg.start) == 1 and seg.length[0] == 784
    assert not seg.split_before[0] and not seg.split_after[0]  # a dropout, not an ABD break
    assert np.abs(np.abs(seg.angle[[0, -1]]) - math.pi).max() < math.radians(2)


def test_fits_are_exact_on_noise_free_arcs():
    a = np.linspace(2.0, 4.0, 9)
    x, y = 1.0 + 0.06 * np.cos(a), 0.5 + 0.06 * np.sin(a)
    mask = np.ones((1, 9), dtype=bool)
    c, info, rms = fit_known_radius(x[None], y[None], mask, np.array([0.06]), 8)
    assert np.allclose(c, [[1.0, 0.5]], atol=1e-9) and rms[0] < 1e-9
    assert np.allclose(info[0], info[0].T) and np.linalg.det(info[0]) > 0
    ct, rt = fit_taubin(x[None], y[None], mask)
    assert np.allclose(ct, [[1.0, 0.5]], atol=1e-9) and abs(rt[0] - 0.06) < 1e-9
    mean, std = inscribed_angle_stats(x[None], y[None], mask)
    assert abs(mean[0] - (math.pi - 1.0)) < 1e-9 and std[0] < 1e-9  # ∠APB = π − arc/2
    assert line_rms(np.arange(5.0)[None], 2 * np.arange(5.0)[None], mask[:, :5])[0] < 1e-12


def monte_carlo(ranges, trials, *, step=STEP_BOOST, config=None, seed=1, **noise):
    """Detection rate, centre RMS [cm], range bias [cm], range/bearing errors and NIS per range."""
    det = CylinderDetector(config or FrontEndConfig())
    rng = np.random.default_rng(seed)
    sensor = np.array([5.0, 5.0])
    out = {}
    for d in ranges:
        hits, err, rho_err, phi_err, nis, pred = 0, [], [], [], [], []
        false = 0
        for _ in range(trials):
            b = rng.uniform(-math.pi, math.pi)
            c = d * np.array([math.cos(b), math.sin(b)])
            world = Floorplan.room(10.0, 10.0, [(*(sensor + c), ROBOT_R)])
            scan = synthetic_scan(world, (*sensor, 0.0), rng, step=step, **noise)
            found = [x for x in det.detect(scan).detections if x.fusable]
            near = [x for x in found if np.hypot(*(x.centre - c)) < 0.15]
            false += len(found) - len(near)
            if near:
                x = near[0]
                hits += 1
                err.append(np.hypot(*(x.centre - c)))
                nu = np.array([x.range - d, (x.bearing - b + math.pi) % (2 * math.pi) - math.pi])
                rho_err.append(nu[0])
                phi_err.append(nu[1])
                nis.append(nu @ np.linalg.solve(x.R, nu))
                pred.append(np.sqrt(np.diag(x.R)))
        out[d] = {
            "rate": hits / trials,
            "rms_cm": 100 * math.sqrt(np.mean(np.square(err))) if err else math.nan,
            "bias_cm": 100 * float(np.mean(rho_err)) if err else math.nan,
            "sigma_rho": float(np.std(rho_err)) if err else math.nan,
            "sigma_phi": float(np.std(phi_err)) if err else math.nan,
            "pred": np.mean(pred, axis=0) if pred else None,
            "nis": np.array(nis),
            "false": false,
        }
    return out


# reference §6.3, R = 6 cm, σ_r = 2 cm, 0.45° step: known-R centre RMS [cm] per range
REFERENCE_KNOWN_R_RMS_CM = {0.5: 0.72, 1.0: 0.99, 2.0: 1.41, 3.0: 1.71}


def test_detection_rate_and_centre_error_vs_range():
    """12 cm cylinder, σ_r = 2 cm, 787 beams per turn (Boost/Sensitivity at 10 Hz)."""
    mc = monte_carlo([0.5, 1.0, 2.0, 3.0, 4.0], 150, sigma_r=0.02)
    for d, ref in REFERENCE_KNOWN_R_RMS_CM.items():
        assert mc[d]["rms_cm"] <= 1.2 * ref, (d, mc[d])
        assert mc[d]["false"] == 0
    assert mc[0.5]["rate"] >= 0.95 and mc[1.0]["rate"] >= 0.95
    assert mc[2.0]["rate"] >= 0.8 and mc[3.0]["rate"] >= 0.65
    # 2·asin(R/4 m) spans 3.8 beams < n_min = 5: the reference's ~3 m limit at 8 k samples/s
    assert mc[4.0]["rate"] <= 0.05


def test_express_mode_halves_the_detection_range():
    mc = monte_carlo([1.0, 2.0], 100, step=STEP_EXPRESS, sigma_r=0.02)
    assert mc[1.0]["rate"] >= 0.85 and mc[2.0]["rate"] <= 0.15  # 3.8 beams at 2 m


def test_range_bias_correction_removes_the_pull_toward_the_sensor():
    raw = monte_carlo([1.0, 2.0], 150, config=FrontEndConfig(range_bias_gain=0.0), seed=3)
    fixed = monte_carlo([1.0, 2.0], 150, seed=3)
    for d in (1.0, 2.0):
        assert -0.7 < raw[d]["bias_cm"] < -0.2  # reference §6.3: −0.40, −0.49 cm
        assert abs(fixed[d]["bias_cm"]) < 0.2


def test_fit_covariance_predicts_the_errors():
    """Fit-only R (R_extra = 0): σ_ρ predicted within ±35 %, σ_φ over-predicted (reference §6.3)."""
    cfg = FrontEndConfig(r_extra=(0.0, 0.0))
    mc = monte_carlo([1.0, 2.0], 200, config=cfg, seed=4, sigma_r=0.02)
    for d in (1.0, 2.0):
        pred_rho, pred_phi = mc[d]["pred"]
        assert 0.65 <= mc[d]["sigma_rho"] / pred_rho <= 1.35, (d, mc[d])
        assert mc[d]["sigma_phi"] <= 1.1 * pred_phi


def test_paper_bearing_noise_is_covered_by_r_extra():
    """The paper's σ_φ = 2° as a whole-measurement bearing error; default R_extra = (2 cm, 2°)."""
    mc = monte_carlo([1.0, 2.0], 150, seed=5, sigma_r=0.02, scan_angle_sigma=math.radians(2))
    for d in (1.0, 2.0):
        assert 0.8 <= mc[d]["sigma_phi"] / math.radians(2.0) <= 1.2
        nis = mc[d]["nis"]
        assert nis.mean() <= 2.6 and np.mean(nis <= 5.99) >= 0.9


def near_wall_trials(gap, trials, seed):
    """Cylinder centre `gap` from the x = 6 m wall, seen from 1.7–2.3 m."""
    det = CylinderDetector()
    rng = np.random.default_rng(seed)
    tally = {"fused": 0, "near_wall": 0, "missed": 0, "false": 0}
    for _ in range(trials):
        y = rng.uniform(2.5, 4.5)
        truth = np.array([2.0 - gap, y - 3.5])
        scan = synthetic_scan(Floorplan.room(6, 7, [(6 - gap, y, ROBOT_R)]), (4, 3.5, 0), rng)
        dets = det.detect(scan).detections
        near = [d for d in dets if np.hypot(*(d.centre - truth)) < 0.1]
        tally["false"] += len(dets) - len(near)
        if any(d.fusable for d in near):
            tally["fused"] += 1
        elif any(d.status is DetectionStatus.NEAR_WALL for d in near):
            tally["near_wall"] += 1
        else:
            tally["missed"] += 1
    return tally


@pytest.mark.parametrize("gap", [0.07, 0.12, 0.2, 0.25])
def test_near_wall_cylinders_are_detected_not_fused(gap):
    tally = near_wall_trials(gap, 80, seed=int(gap * 100))
    assert tally["fused"] == 0 and tally["false"] == 0
    assert tally["near_wall"] >= 0.7 * 80, tally


def test_cylinder_clear_of_walls_is_fused():
    tally = near_wall_trials(0.6, 80, seed=9)
    assert tally["fused"] >= 0.9 * 80 and tally["false"] == 0, tally


def test_occluded_arc_is_flagged_and_inflate_policy_fuses_it():
    # a post at 1.3 m partly hidden behind robot 2's cylinder at 0.7 m
    rng = np.random.default_rng(11)
    world = Floorplan.room(6, 7, [(3.7, 3.5, ROBOT_R), (4.3, 3.37, ROBOT_R)])
    statuses = {"reject": [], "inflate": []}
    covs = {"reject": [], "inflate": []}
    for policy in statuses:
        det = CylinderDetector(FrontEndConfig(occlusion=policy))
        for _ in range(30):
            for d in det.detect(synthetic_scan(world, (3.0, 3.5, 0.0), rng)).detections:
                if abs(d.range - 1.3) < 0.1:
                    statuses[policy].append(d.status)
                    covs[policy].append(np.trace(d.centre_cov))
    assert statuses["reject"] and set(statuses["reject"]) == {DetectionStatus.OCCLUDED}
    assert set(statuses["inflate"]) == {DetectionStatus.OCCLUDED_INFLATED}
    assert all(s.fusable for s in statuses["inflate"])
    assert np.median(covs["inflate"]) > 2.0 * np.median(covs["reject"])


def test_mount_transform_moves_detections_into_base_link():
    rng = np.random.default_rng(12)
    world = Floorplan.room(6, 7, [(4.0, 4.5, ROBOT_R)])
    mount = (0.1, 0.0, math.pi)  # laser 10 cm ahead, mounted backwards (rplidar_ros yaw π)
    det = CylinderDetector(FrontEndConfig(mount=mount))
    # sensor pose in the world: base_link at (3, 3.5, 0) -> laser at (3.1, 3.5, π)
    d = next(x for x in det.detect(synthetic_scan(world, (3.1, 3.5, math.pi), rng)).detections)
    assert np.hypot(*(d.centre - np.array([1.0, 1.0]))) < 0.03


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"frontend\.occlusion"):
        FrontEndConfig(occlusion="drop")
    with pytest.raises(ConfigError, match="radius"):
        CylinderClass("robot", -1.0)
    with pytest.raises(ConfigError, match=r"frontend\.cylinders"):
        FrontEndConfig(cylinders=(CylinderClass("a", 0.06), CylinderClass("a", 0.05)))


# ---------------------------------------------------------------- association


def scene():
    """Robot 2 (6 cm) and two landmark posts (5 cm and 10 cm) in a room."""
    cfg = FrontEndConfig(
        cylinders=(
            CylinderClass("robot", 0.06),
            CylinderClass("post", 0.05),
            CylinderClass("pillar", 0.10),
        )
    )
    truth = {"robot2": (1.5, 0.4), "L1": (0.8, -0.9), "L2": (2.0, 1.2)}
    world = Floorplan.room(
        6, 7, [(3 + 1.5, 3.5 + 0.4, 0.06), (3 + 0.8, 3.5 - 0.9, 0.05), (3 + 2.0, 3.5 + 1.2, 0.10)]
    )
    return cfg, truth, world


def test_association_assigns_robot_and_landmarks():
    cfg, truth, world = scene()
    det = CylinderDetector(cfg)
    rng = np.random.default_rng(13)
    correct = total = 0
    for _ in range(30):
        found = det.detect(synthetic_scan(world, (3.0, 3.5, 0.0), rng))
        # predictions 5 cm off with 10 cm std; robot 2 with no class restriction
        targets = [
            Target.from_position(k, np.array(p) + rng.normal(0, 0.05, 2), 0.01 * np.eye(2))
            for k, p in truth.items()
        ]
        result = associate(found.detections, targets)
        for d in result.associated:
            total += 1
            correct += np.hypot(*(d.centre - np.array(truth[d.target]))) < 0.1
            assert d.d2 <= 5.99
        assert result.counts["ambiguous"] == 0
    assert total >= 80 and correct == total


def test_association_gates_ambiguity_duplicates_and_classes():
    cfg, truth, world = scene()
    found = CylinderDetector(cfg).detect(
        synthetic_scan(world, (3.0, 3.5, 0.0), np.random.default_rng(14))
    )
    robot = min(found.detections, key=lambda d: np.hypot(*(d.centre - truth["robot2"])))
    p = robot.centre
    off = p + np.array([1.0, 0.0])
    far = associate([robot], [Target.from_position("robot2", off, 0.001 * np.eye(2))])
    assert far.counts["gated_out"] == 1 and not far.associated
    twins = [
        Target.from_position("a", p, 0.01 * np.eye(2)),
        Target.from_position("b", p + 0.01, 0.01 * np.eye(2)),
    ]
    amb = associate([robot], twins)
    assert amb.counts["ambiguous"] == 1 and not amb.associated
    dup = associate([robot, robot], [twins[0]])
    assert dup.counts["associated"] == 1 and dup.counts["duplicate"] == 1
    other = "pillar" if robot.cls != "pillar" else "post"
    wrong_class = associate([robot], [Target.from_position("L", p, 0.01 * np.eye(2), cls=other)])
    assert wrong_class.counts["gated_out"] == 1
    near_wall = associate([_replace_status(robot)], [twins[0]])
    assert near_wall.counts["not_fusable"] == 1 and not near_wall.associated


def _replace_status(d):
    from dataclasses import replace

    return replace(d, status=DetectionStatus.NEAR_WALL)


def test_association_uses_the_joint_covariance_supplied():
    """A prediction 30 cm off gates out with a tight S_pred and passes with the joint one."""
    cfg, truth, world = scene()
    found = CylinderDetector(cfg).detect(
        synthetic_scan(world, (3.0, 3.5, 0.0), np.random.default_rng(15))
    )
    robot = min(found.detections, key=lambda d: np.hypot(*(d.centre - truth["robot2"])))
    z = robot.z + np.array([0.3, 0.0])
    tight = associate([robot], [Target("robot2", z, np.diag([1e-4, 1e-4]))])
    joint = associate([robot], [Target("robot2", z, np.diag([0.04, 1e-4]))])
    assert tight.counts["gated_out"] == 1 and joint.counts["associated"] == 1


def test_flank_eigenpair_matches_numpy_eigh():
    from dcl_hil.estimator.frontend.walls import _smallest_eigen

    rng = np.random.default_rng(3)
    mats = [np.diag([2.0, 1.0]), np.diag([1.0, 2.0]), np.array([[1.0, 0.5], [0.5, 1.0]])]
    for _ in range(200):
        a = rng.normal(size=(2, 2)) * rng.uniform(1e-4, 1.0)
        mats.append(a @ a.T)
    for c in mats:
        lam, v = _smallest_eigen(c)
        evals, evecs = np.linalg.eigh(c)
        assert abs(lam - evals[0]) <= 1e-12 * max(1.0, evals[1])
        assert abs(abs(np.dot(v, evecs[:, 0])) - 1.0) < 1e-9  # same line, either sign


def test_known_radius_fit_survives_a_point_on_its_centre():
    """The fit starts at the centroid pushed out by R, here exactly on the point (3, 0): that
    point has no direction, so it is kept out of the step instead of dividing by zero."""
    x, y = np.array([[1.0, 3.0, 2.0, 2.0]]), np.array([[0.0, 0.0, 1.0, -1.0]])
    with np.errstate(all="raise"):
        c, info, rms = fit_known_radius(x, y, np.ones((1, 4), dtype=bool), np.array([1.0]), 8)
    assert np.all(np.isfinite(c)) and np.all(np.isfinite(info)) and np.isfinite(rms[0])
    assert np.allclose(c, [[2.0, 0.0]], atol=1e-9) and rms[0] < 1e-9  # the unit circle about (2, 0)


def test_the_detector_steps_are_each_short_enough_to_read():
    import ast
    import inspect

    from dcl_hil.estimator.frontend import pipeline

    tree = ast.parse(inspect.getsource(pipeline))
    lengths = {
        node.name: node.end_lineno - node.lineno + 1
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef)
    }
    assert {name: n for name, n in lengths.items() if n > 60} == {}
