"""The saved noise model (eval.noise_model) and its fit (eval.mrclam_calibration): a fit on
synthetic MRCLAM-shaped data with known noise recovers it, the YAML file round-trips, and every
kind of bad file is one line naming the field, exit 2, before any dataset is read."""

from __future__ import annotations

import itertools
import pathlib

import numpy as np
import pytest
import yaml

from dcl_hil import cli
from dcl_hil.datasets.mrclam import MrclamDataset, RobotData
from dcl_hil.eval import noise_model
from dcl_hil.eval.mrclam_calibration import (
    FitOptions,
    correlation_function,
    fit,
    window_inflation,
)

LANDMARKS = {6: (0.0, 0.0), 7: (4.0, 0.0), 8: (0.0, 4.0), 9: (4.0, 4.0), 10: (2.0, -2.0)}
SIGMA_R, SIGMA_R_PER_M, SIGMA_B, RANGE_BIAS = 0.02, 0.03, 0.01, 0.04
SIGMA_V, SIGMA_W = 0.02, 0.02  # m/s/√Hz, rad/s/√Hz, at rest
VAR_V_PER_M, VAR_W_PER_RAD = 4e-4, 0.004  # m² per metre driven, rad² per radian turned
LAG, LATENCY = 0.2, 0.04  # s: commands act this much late; images are taken this much early
CAMERAS = {1: (0.01, -0.02), 2: (-0.02, 0.03)}  # per robot: bearing error β₀ + k·β [rad]
RANGE_PER_M_RAD2 = -0.01  # the range scale error grows with bearing² (c₂)


def synthetic(seed: int = 1, span: float = 300.0, outliers: float = 0.03) -> MrclamDataset:
    """Two robots turning one way at commands that change every 3 s (V in {0.05, 0.1} m/s,
    |ω| in {0.1, 0.3} rad/s: they stay among the landmarks), executed LAG s late with white
    input noise whose density grows with |V| and |ω| as in ProcessNoise; 5 Hz landmark and
    robot measurements (within ±1.2 rad of the heading) of the pose LATENCY s before their
    stamp, with the known σ_r(ρ), σ_b, range bias b₀ + c₂·ρ·β², each robot's camera bearing
    error (CAMERAS) and a fraction of gross outliers."""
    rng = np.random.default_rng(seed)
    dt = 0.01
    t = np.arange(0.0, span, dt)
    robots = {}
    for n, start in {1: (2.0, 1.0, 0.0), 2: (2.0, 3.0, np.pi)}.items():
        stamps = np.arange(0.0, span, 0.14)
        segment = (stamps // 3).astype(int)
        v_seg = rng.choice([0.05, 0.1], segment.max() + 1)
        w_seg = rng.choice([0.1, 0.3], segment.max() + 1) * (1 if n == 1 else -1)
        odo = np.column_stack([stamps, v_seg[segment], w_seg[segment]])
        k = np.clip(np.searchsorted(stamps, t - LAG, side="right") - 1, 0, None)
        v_cmd, w_cmd = odo[k, 1] * (t >= LAG), odo[k, 2] * (t >= LAG)
        q_v = SIGMA_V**2 + VAR_V_PER_M * np.abs(v_cmd)
        q_w = SIGMA_W**2 + VAR_W_PER_RAD * np.abs(w_cmd)
        v = v_cmd + rng.normal(0, 1, len(t)) * np.sqrt(q_v / dt)
        w = w_cmd + rng.normal(0, 1, len(t)) * np.sqrt(q_w / dt)
        th = start[2] + np.concatenate([[0.0], np.cumsum(w[:-1] * dt)])
        x = start[0] + np.concatenate([[0.0], np.cumsum(v[:-1] * np.cos(th[:-1]) * dt)])
        y = start[1] + np.concatenate([[0.0], np.cumsum(v[:-1] * np.sin(th[:-1]) * dt)])
        gt = np.column_stack([t, x, y, np.angle(np.exp(1j * th))])
        robots[n] = RobotData(odo, np.zeros((0, 4)), gt)
    lat = round(LATENCY / dt)  # the pose an image at stamp t[k] shows: t[k − lat]
    for n, rd in robots.items():
        rows = []
        k = np.arange(lat, len(t), 20)  # 5 Hz
        for subject in [*LANDMARKS, 3 - n]:
            if subject in LANDMARKS:
                target = np.tile(LANDMARKS[subject], (len(k), 1))
            else:
                target = robots[subject].groundtruth[k - lat, 1:3]
            pose = rd.groundtruth[k - lat, 1:4]
            d = target - pose[:, :2]
            rho = np.hypot(d[:, 0], d[:, 1])
            beta = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2])))
            r = rho + RANGE_BIAS + RANGE_PER_M_RAD2 * rho * beta**2
            r += rng.normal(0, 1, len(k)) * (SIGMA_R + SIGMA_R_PER_M * rho)
            b0, scale = CAMERAS[n]
            b = beta + b0 + scale * beta + rng.normal(0, SIGMA_B, len(k))
            b = np.angle(np.exp(1j * b))
            seen = np.abs(beta) < 1.2  # the camera's field of view
            bad = rng.random(len(k)) < outliers
            r[bad] += rng.choice([-1, 1], bad.sum()) * rng.uniform(0.4, 0.9, bad.sum())
            rows.append(np.column_stack([t[k], np.full(len(k), subject), r, b])[seen])
        rd.measurements = np.concatenate(rows)
        rd.measurements = rd.measurements[np.argsort(rd.measurements[:, 0], kind="stable")]
    return MrclamDataset(pathlib.Path("synthetic"), robots, LANDMARKS, {})


@pytest.fixture(scope="module")
def model() -> noise_model.NoiseModel:
    data = synthetic(span=600.0)
    return fit(data, 0.0, 600.0, FitOptions(memory_s=2.0))


@pytest.mark.parametrize("kind", ["landmark", "robot"])
def test_fit_recovers_known_noise(model, kind) -> None:
    k = model.kinds[kind]
    for rho in (1.0, 3.0) if kind == "landmark" else (2.0, 3.0):  # where that kind has data
        assert k.raw_sigmas(rho)[0] == pytest.approx(SIGMA_R + SIGMA_R_PER_M * rho, rel=0.15)
        assert k.raw_sigmas(rho)[1] == pytest.approx(SIGMA_B, rel=0.15)
        assert sum(k.bias(rho)) == pytest.approx(RANGE_BIAS, abs=0.01)
    # the robots see each other over a narrower part of the image: c₂ is less well determined
    tolerance = 0.003 if kind == "landmark" else 0.008
    assert k.range_bias_per_m_rad2 == pytest.approx(RANGE_PER_M_RAD2, abs=tolerance)
    assert abs(k.corr_rb) < 0.1 and abs(k.rho_range) < 0.1 and abs(k.rho_bearing) < 0.1
    assert k.inflation_range < 1.3 and k.inflation_bearing < 1.3  # white noise: ≈ no inflation
    assert k.corr_lags_s and max(map(abs, k.corr_range + k.corr_bearing)) < 0.1
    assert 0.015 < k.outliers / (k.count + k.outliers) < 0.06  # the 3 % gross errors, gated


def test_fit_recovers_odometry_density(model) -> None:
    """The densities and their growth with the motion, in the filter's units (a density is the
    variance over a span divided by its length: the span is 2 s so that a wrong power of it
    shows)."""
    noise = model.odometry.process_noise()
    for v, w in itertools.product((0.05, 0.1), (0.1, 0.3)):
        q_v, q_w = noise.densities(v, w)
        assert q_v == pytest.approx(SIGMA_V**2 + VAR_V_PER_M * v, rel=0.25)
        assert q_w == pytest.approx(SIGMA_W**2 + VAR_W_PER_RAD * w, rel=0.25)


def test_fit_recovers_each_camera(model) -> None:
    """Each robot's bearing error (mount yaw β₀, focal-length scale k), fitted on both kinds."""
    assert sorted(model.cameras) == [1, 2]
    for n, (b0, scale) in CAMERAS.items():
        assert model.cameras[n].bearing_bias == pytest.approx(b0, abs=0.002)
        assert model.cameras[n].bearing_scale == pytest.approx(scale, abs=0.003)


def test_correct_removes_camera_then_kind_biases(model) -> None:
    """NoiseModel.correct inverts what the synthetic sensor added (up to k² and the noise)."""
    beta, rho = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 2.0, 3.0])
    b0, scale = CAMERAS[2]
    measured_r = rho + RANGE_BIAS + RANGE_PER_M_RAD2 * rho * beta**2
    r, b = model.correct(2, np.array([False, True, False]), measured_r, beta + b0 + scale * beta)
    assert r == pytest.approx(rho, abs=0.015) and b == pytest.approx(beta, abs=0.004)


def test_fit_recovers_the_lags(model) -> None:
    """The commands' delay and the camera's latency, from ground truth alone."""
    assert model.command_lag_s == pytest.approx(LAG, abs=0.03)
    assert model.camera_latency_s == pytest.approx(LATENCY, abs=0.01)


def test_window_inflation_counts_the_correlated_measurements() -> None:
    """White residuals: no inflation; a pair's error held over its 4 s window (8 measurements
    0.5 s apart): the variance of their sum is 8× that of independent ones."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 400.0, 0.5)
    res = np.column_stack([np.ones(len(t)), np.full(len(t), 7.0), t])
    assert window_inflation(res, rng.normal(size=len(t)), 4.0) == pytest.approx(1.0, abs=0.15)
    held = np.repeat(rng.normal(size=len(t) // 8), 8)
    assert window_inflation(res, held, 4.0) == pytest.approx(8.0)
    two_pairs = np.vstack([res, res + np.array([1.0, 0.0, 0.0])])  # a second observer
    assert window_inflation(two_pairs, np.concatenate([held, -held]), 4.0) == pytest.approx(8.0)


def test_correlation_function_recovers_a_gauss_markov_error() -> None:
    """Residuals of a first-order Gauss–Markov error sampled every 0.5 s (lag-1 correlation
    0.8): the measured correlation at each lag is 0.8^(lag/0.5), up to the memory."""
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 2000.0, 0.5)
    z = np.empty(len(t))
    z[0] = rng.normal()
    for i in range(1, len(t)):
        z[i] = 0.8 * z[i - 1] + 0.6 * rng.normal()
    res = np.column_stack([np.ones(len(t)), np.full(len(t), 7.0), t])
    lags, (corr,) = correlation_function(res, [z], memory=4.0)
    assert max(lags) < 4.0 and len(lags) >= 4
    assert corr == pytest.approx([0.8 ** (lag / 0.5) for lag in lags], abs=0.06)


def test_neighbour_inflation_counts_a_pairs_measurements_within_the_memory(model) -> None:
    """k_i = 1 + Σ_j ρ̂(|t_i − t_j|) over the pair's other measurements within the memory: one
    sighting alone gets its raw R; n within the memory at a constant ρ̂ = 0.5 get 1 + 0.5·(n−1)."""
    from dataclasses import replace

    k = replace(model.kinds["landmark"], corr_lags_s=(0.0, 10.0), corr_range=(0.5, 0.5),
                corr_bearing=(0.2, 0.2), memory_s=4.0)  # fmt: skip
    burst = np.array([0.0, 0.5, 1.0, 1.5, 100.0])  # four within 4 s, then one alone
    k_r, k_b = k.neighbour_inflation(burst)
    assert k_r == pytest.approx([2.5, 2.5, 2.5, 2.5, 1.0])
    assert k_b == pytest.approx([1.6, 1.6, 1.6, 1.6, 1.0])
    R = k.R(2.0, (k_r[0], k_b[0]))
    s_r, s_b = k.raw_sigmas(2.0)
    assert R[0, 0] == pytest.approx(2.5 * s_r**2) and R[1, 1] == pytest.approx(1.6 * s_b**2)


def test_round_trip(model, tmp_path) -> None:
    path = tmp_path / "noise.yaml"
    noise_model.dump(model, path)
    assert path.read_text().startswith(f"schema: {noise_model.SCHEMA}\n")
    again = noise_model.load(path)
    assert again == model
    for kind in noise_model.KINDS:
        assert np.array_equal(again.kinds[kind].R(2.5), model.kinds[kind].R(2.5))


def _mutations() -> dict[str, tuple]:
    """name → (function editing the parsed file, the field the error must name)."""

    def setter(path, value):
        def edit(doc):
            *parents, last = path
            for p in parents:
                doc = doc[p]
            if value is KeyError:
                del doc[last]
            else:
                doc[last] = value

        return edit

    lm = ("kinds", "landmark")
    return {
        "wrong schema": (setter(("schema",), "dcl_hil.noise/3"), "noise.schema"),
        "no cameras": (setter(("cameras",), KeyError), "noise.cameras"),
        "camera id": (setter(("cameras", "left"), {}), "noise.cameras.left"),
        "camera field": (
            setter(("cameras", "1", "bearing_scale"), None),
            "noise.cameras.1.bearing",
        ),
        "/2 field in /1": (
            lambda doc: doc.__setitem__("schema", noise_model.SCHEMA_1),
            "noise.cameras",
        ),
        "lags": (setter((*lm, "corr_lags_s"), [1.0, 0.5]), "noise.kinds.landmark.corr_lags_s"),
        "lag count": (setter((*lm, "corr_range"), [0.5]), "noise.kinds.landmark.corr_range"),
        "lag values": (setter((*lm, "corr_bearing"), "0.5"), "noise.kinds.landmark.corr_bearing"),
        "missing field": (setter((*lm, "sigma_b"), KeyError), "noise.kinds.landmark.sigma_b"),
        "missing kind": (setter(("kinds", "robot"), KeyError), "noise.kinds.robot"),
        "unknown kind": (setter(("kinds", "lidar"), {}), "noise.kinds.lidar"),
        "unknown field": (setter((*lm, "sigma_x"), 1.0), "noise.kinds.landmark.sigma_x"),
        "non-finite": (setter((*lm, "sigma_r"), float("nan")), "noise.kinds.landmark.sigma_r"),
        "infinite": (setter(("odometry", "sigma_v"), float("inf")), "noise.odometry.sigma_v"),
        "negative σ": (setter(("kinds", "robot", "sigma_b"), -0.01), "noise.kinds.robot.sigma_b"),
        "string": (setter((*lm, "sigma_r_per_m"), "0.1"), "noise.kinds.landmark.sigma_r_per_m"),
        "correlation": (setter((*lm, "corr_rb"), 1.5), "noise.kinds.landmark.corr_rb"),
        "deflation": (setter((*lm, "inflation_range"), 0.5), "noise.kinds.landmark.inflation"),
        "not a mapping": (lambda doc: doc.__setitem__("kinds", [1, 2]), "noise.kinds"),
        "latency": (setter(("camera_latency_s",), "30 ms"), "noise.camera_latency_s"),
        "no latency": (setter(("camera_latency_s",), KeyError), "noise.camera_latency_s"),
        "negative rate": (setter(("odometry", "var_w_per_rad"), -1.0), "noise.odometry.var_w"),
    }


@pytest.mark.parametrize("case", list(_mutations()))
def test_bad_file_is_one_line_naming_the_field(model, tmp_path, capsys, case) -> None:
    edit, field = _mutations()[case]
    doc = yaml.safe_load(yaml.safe_dump(noise_model._plain(model.as_dict())))
    edit(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    # the dataset folder does not exist: the file must be refused before it is looked for
    assert cli.main(["mrclam", str(tmp_path / "no-dataset"), "--noise", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"dcl-hil: error: {field}")


def test_reads_a_schema_1_file(model, tmp_path) -> None:
    """A /1 file (no cameras, no bearing-dependent range scale) is still read, as those zero."""
    doc = noise_model._plain(model.as_dict())
    doc["schema"] = noise_model.SCHEMA_1
    del doc["cameras"]
    for kind in noise_model.KINDS:
        for name in ("range_bias_per_m_rad2", *noise_model.V1_CORRELATION):
            del doc["kinds"][kind][name]
    path = tmp_path / "v1.yaml"
    path.write_text(yaml.safe_dump(doc))
    old = noise_model.load(path)
    assert old.cameras == {} and old.kinds["landmark"].range_bias_per_m_rad2 == 0.0
    assert old.kinds["landmark"].corr_lags_s == ()  # its R is the constant inflation
    assert old.kinds["robot"].sigma_b == model.kinds["robot"].sigma_b
    assert old.odometry == model.odometry


@pytest.mark.parametrize("text", ["schema: [unclosed", "just a string", ""])
def test_unparsable_file_is_one_line(tmp_path, capsys, text) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert cli.main(["mrclam", str(tmp_path), "--noise", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("--noise" in err or "noise:" in err)


def test_noise_names_a_missing_file(tmp_path, capsys) -> None:
    assert cli.main(["mrclam", str(tmp_path), "--noise", str(tmp_path / "nope.yaml")]) == 2
    assert "--noise" in capsys.readouterr().err
