"""MRCLAM dataset 6 end to end (loader, all seven methods, metrics JSON) and the CLI.

One full run per session (module fixture, ~25 s CPU for all methods over the 772 s span); the
targets checked are those of issue 5 under the reference protocol of estimation.md §9.6. The
MRCLAM "CCL"/"DCL" of the reference used landmarks, i.e. this package's CCL-LM / DCL-LM.
"""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys

import pytest

from dcl_hil.datasets import mrclam
from dcl_hil.eval import noise_model
from dcl_hil.eval.mrclam_calibration import fit
from dcl_hil.eval.mrclam_experiment import run_mrclam
from tests.conftest import REPO


@pytest.fixture(scope="module")
def d6(shared_dir):
    return shared_dir / "data" / "mrclam" / "MRCLAM_Dataset6"


@pytest.fixture(scope="module")
def report(d6):
    return run_mrclam(d6)


def test_loader_maps_barcodes_and_counts_unknowns(d6):
    data = mrclam.load(d6)
    assert data.barcodes[5] == 1 and data.barcodes[14] == 2 and data.barcodes[25] == 20
    assert data.counts["unknown_barcode"] == 6  # barcodes 43, 34, 50 (estimation.md §9.1)
    assert len(data.landmarks) == 15
    t0, t1 = data.common_span
    assert t1 - t0 == pytest.approx(772, abs=1)


def test_loader_reads_plain_files_and_zeroes_stale_commands(tmp_path, d6):
    for src in d6.iterdir():
        (tmp_path / src.name.removesuffix(".gz")).write_bytes(gzip.decompress(src.read_bytes()))
    data = mrclam.load(tmp_path)
    assert data.counts == mrclam.load(d6).counts
    odo = data.robots[1].odometry
    t_last = odo[-1, 0]
    cmds = mrclam.commands(odo[:100], odo[0, 0], odo[99, 0] + 5.0, stale_after=1.5)
    assert cmds[-1] == (pytest.approx(odo[99, 0] + 1.5), 0.0, 0.0)
    assert t_last > odo[99, 0]
    with pytest.raises(mrclam.DatasetError, match="not a directory"):
        mrclam.load(tmp_path / "nowhere")


def test_dataset6_targets(report):
    team = {name: m["team"] for name, m in report["methods"].items()}
    print(json.dumps({k: {m: round(v[m], 3) for m in ("rmse_pos", "rmse_theta", "mean_nees")}
                      for k, v in team.items()}, indent=1))  # fmt: skip
    assert set(team) == {"DR", "SL", "CCL", "DCL", "CCL-LM", "DCL-LM", "NAIVE"}
    assert team["DR"]["rmse_pos"] == pytest.approx(2.6, abs=0.15)
    assert team["CCL-LM"]["rmse_pos"] < team["SL"]["rmse_pos"]
    assert team["DCL-LM"]["rmse_pos"] < team["SL"]["rmse_pos"]
    # reproduces the reference implementation (±10 %, estimation.md §9.7): CCL 0.196, DCL 0.214
    assert team["CCL-LM"]["rmse_pos"] == pytest.approx(0.196, rel=0.1)
    assert team["DCL-LM"]["rmse_pos"] == pytest.approx(0.214, rel=0.1)
    # relative-only CL cannot observe the global pose: better than DR, far from the -LM variants
    assert team["CCL-LM"]["rmse_pos"] < team["CCL"]["rmse_pos"] < team["DR"]["rmse_pos"]
    # NAIVE is the most overconfident of the cooperative filters with landmarks
    assert team["NAIVE"]["mean_nees"] > team["CCL-LM"]["mean_nees"]
    for name in ("CCL-LM", "DCL-LM"):
        counts = report["counts"][name]["robot"]
        assert counts["fused"] + counts["gated"] == counts["received"]
    assert report["comm"]["DCL-LM"]["bytes"] > 0


def test_dataset6_held_out_calibration_meets_the_targets(d6, tmp_path):
    """Noise fitted on the first half of the span, scored on the second half only. Issue 13 §1
    asks for CCL-LM ≤ 0.075 m, DCL-LM ≤ 0.080 m and mean pose NEES within [2, 4]. Measured
    0.0541 / 0.0543 m, NEES 3.35 / 3.00 (docs/estimator.md); the bounds are those + 3 mm, below
    the model without the camera terms (0.0789 / 0.0808 m), the camera terms with a constant
    inflation (0.0560 / 0.0566 m) and main (0.080 / 0.085 m)."""
    rep = run_mrclam(d6, methods=["SL", "CCL-LM", "DCL-LM"], noise="holdout", plot_dir=tmp_path)
    t0, span = rep["dataset"]["t0"], rep["dataset"]["span_s"]
    assert rep["dataset"]["scored_from_t"] == pytest.approx(t0 + 0.5 * span)
    model = rep["dataset"]["noise_model"]
    assert model["provenance"]["t1"] == pytest.approx(t0 + 0.5 * span)
    landmark = model["kinds"]["landmark"]
    assert 0.8 < landmark["rho_range"] < 1.0 and 0.3 < landmark["rho_bearing"] < 0.8
    assert 0.5 < landmark["corr_range"][-1] < 0.8 and landmark["corr_lags_s"][-1] < 10.0
    assert -0.6 < landmark["range_bias_per_m_rad2"] < -0.3  # ≈ −0.45: −10 % at |β| = 0.5 rad
    assert -0.03 < model["cameras"][4]["bearing_bias"] < -0.015  # robot 4's camera: ≈ −23 mrad
    assert 0.15 <= model["odometry"]["command_lag_s"] <= 0.3  # ≈0.23 s
    assert 0.015 <= model["camera_latency_s"] <= 0.045  # ≈30 ms
    team = {name: m["team"] for name, m in rep["methods"].items()}
    print({k: (round(v["rmse_pos"], 4), round(v["mean_nees"], 2)) for k, v in team.items()})
    assert team["CCL-LM"]["rmse_pos"] <= 0.057 and team["DCL-LM"]["rmse_pos"] <= 0.0575
    assert team["CCL-LM"]["rmse_pos"] < team["SL"]["rmse_pos"] > team["DCL-LM"]["rmse_pos"]
    for name in ("CCL-LM", "DCL-LM"):
        assert 2.0 <= team[name]["mean_nees"] <= 4.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["errors.png", "nees.png",
                                                          "trajectories.png"]  # fmt: skip


def test_a_saved_first_half_model_gives_the_holdout_figures(d6, tmp_path):
    """Calibrate once, use anywhere: the model `holdout` fits, written to a file and read back,
    applied with `score="second-half"` gives exactly the holdout figures (on a 120 s window, to
    keep the suite fast; the full-span figures are in docs/estimator.md)."""
    data = mrclam.load(d6)
    window, methods = (0.0, 120.0), ["SL", "CCL-LM"]
    held = run_mrclam(d6, methods=methods, window=window, data=data, noise="holdout")
    path = tmp_path / "first-half.yaml"
    t0 = data.common_span[0]
    noise_model.dump(fit(data, t0, t0 + 60.0), path)
    again = run_mrclam(d6, methods=methods, window=window, data=data,
                       noise=noise_model.load(path), score="second-half")  # fmt: skip
    assert again["dataset"]["scored_from_t"] == held["dataset"]["scored_from_t"]
    assert again["dataset"]["noise_model"] == held["dataset"]["noise_model"]
    assert again["methods"] == held["methods"]


def test_cli_fits_a_model_and_applies_it(tmp_path, d6):
    """--fit-noise writes the model, --noise FILE runs with it (DR, SL: the fast methods),
    with a progress bar on stderr."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    model, out = tmp_path / "d6.yaml", tmp_path / "m.json"
    fitted = subprocess.run(
        [sys.executable, "-m", "dcl_hil", "mrclam", str(d6), "--fit-noise", str(model)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert fitted.returncode == 0, fitted.stderr
    assert "wrote" in fitted.stdout and model.read_text().startswith("schema: dcl_hil.noise/2")
    proc = subprocess.run(
        [sys.executable, "-m", "dcl_hil", "mrclam", str(d6), "--methods", "DR,SL",
         "--json", str(out), "--eval-dt", "1.0", "--noise", str(model)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "event" in proc.stderr  # the tqdm bar
    data = json.loads(out.read_text())
    assert data["dataset"]["noise"] == "model"
    assert data["dataset"]["noise_model"]["provenance"]["dataset"] == "MRCLAM_Dataset6"
    assert set(data["methods"]) == {"DR", "SL"}
    assert {"robot1", "robot5", "team"} <= set(data["methods"]["SL"])
    bad = subprocess.run([sys.executable, "-m", "dcl_hil", "mrclam", str(tmp_path)],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
