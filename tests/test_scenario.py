"""Scenario files: the packaged ones load with the paper's values; mistakes are one-line errors."""

from __future__ import annotations

import copy
import subprocess
import sys

import pytest
import yaml

from dcl_hil.errors import ConfigError
from dcl_hil.scenario import SCENARIO_DIR, load_scenario, packaged_scenarios, parse_scenario
from tests.conftest import REPO


@pytest.fixture(scope="module")
def raw() -> dict:
    return yaml.safe_load((SCENARIO_DIR / "paper-experiment.yaml").read_text())


def test_packaged_scenarios_load() -> None:
    assert {"paper-experiment", "paper-simulation", "bench-static"} <= set(packaged_scenarios())
    for name in packaged_scenarios():
        s = load_scenario(name)
        # a generated team is named by its size (team-4 by default), so its outputs say which
        assert s.name == (f"{name}-{len(s.robots)}" if name == "team" else name)
        assert len(s.trials) == s.protocol.trials


def test_paper_experiment_matches_the_paper() -> None:
    s = load_scenario()  # the default
    assert s.name == "paper-experiment"
    assert (s.room.width, s.room.length) == (6.0, 7.0)
    assert (s.protocol.trials, s.protocol.steps, s.protocol.step) == (10, 130, 0.166)
    assert s.protocol.duration == pytest.approx(21.58)
    assert (s.lidar.range_sigma, s.lidar.angle_sigma_deg, s.lidar.scan_hz) == (0.02, 2.0, 10.0)
    r1, r2 = s.robots
    assert r1.lidar is not None and r1.target is None
    assert r2.lidar is None and r2.target is not None and r2.target.diameter == 0.12
    for r in s.robots:
        assert r.wheels.diameter == 0.125 and r.encoders.counts_per_rev == 980
        assert r.encoders.transport in ("md49", "can") and r.encoders.rate_hz == 6.0
    assert s.physics.ground_truth_hz == 120.0
    assert len(s.landmarks) >= 3
    # different initial poses and profiles in every trial
    starts = {(t.initial["robot1"].x, t.initial["robot2"].x) for t in s.trials}
    profiles = {t.motion["robot1"] for t in s.trials}
    assert len(starts) == 10 and len(profiles) == 10
    assert len({t.seed for t in s.trials}) == 10


def test_simulation_and_static() -> None:
    sim = load_scenario("paper-simulation")
    assert (sim.protocol.duration, sim.protocol.step) == (pytest.approx(100.0), 0.1)
    static = load_scenario("bench-static")
    assert all(
        static.trial(0).command(r.name, t) == (0.0, 0.0) for r in static.robots for t in (0, 3)
    )


def test_commands_are_piecewise_constant() -> None:
    tr = load_scenario().trial(0)
    first = tr.motion["robot1"][0]
    assert tr.command("robot1", 0.0) == (first.v, first.w)
    assert tr.command("robot1", first.duration - 1e-6) == (first.v, first.w)
    assert tr.command("robot1", 1e6) == (0.0, 0.0)


def _error(data: dict) -> str:
    with pytest.raises(ConfigError) as info:
        parse_scenario(data)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda d: d.update(colour="red"), "colour", "unknown key"),
        (
            lambda d: d["robots"][1]["wheels"].update(diamter=0.1),
            "robots[1].wheels.diamter",
            "unknown key",
        ),
        (
            lambda d: d["robots"][0]["wheels"].update(diameter="big"),
            "robots[0].wheels.diameter",
            "not a number",
        ),
        (
            lambda d: d["robots"][0]["wheels"].update(diameter=-0.1),
            "robots[0].wheels.diameter",
            ">= 0.01",
        ),
        (lambda d: d["lidar"].update(mode="Turbo"), "lidar.mode", "Sensitivity"),
        (
            lambda d: d["robots"][0]["encoders"].update(transport="usb"),
            "robots[0].encoders.transport",
            "md49, can",
        ),
        (
            lambda d: d["robots"][0]["encoders"].update(md49_baudrate=115200),
            "robots[0].encoders.md49_baudrate",
            "9600 or 38400",
        ),
        (lambda d: d["protocol"].update(trials=3), "trials", "protocol.trials is 3"),
        (
            lambda d: d["trials"][2]["initial"].update(robot2=[9.0, 1.0, 0.0]),
            "trials[2].initial.robot2",
            "outside the room",
        ),
        (
            lambda d: d["trials"][0]["motion"]["robot1"].__setitem__(0, [1.0, 2.0, 0.0]),
            "trials[0].motion.robot1[0][1]",
            "0.8 m/s",
        ),
        (
            lambda d: d["trials"][0]["motion"]["robot1"].__setitem__(0, [1.0, 0.1]),
            "trials[0].motion.robot1[0]",
            "duration, v, w",
        ),
        (
            lambda d: d["trials"][0]["initial"].pop("robot1"),
            "trials[0].initial.robot1",
            "is required",
        ),
        (lambda d: d["link"].update(loss=1.5), "link.loss", "<= 1"),
        (lambda d: d["link"].update(outages=[[5.0, 2.0]]), "link.outages[0]", "after start"),
        (lambda d: d["robots"][1].update(name="robot1"), "robots[1].name", "another robot"),
        (lambda d: d["landmarks"][1].update(id=1), "landmarks[1].id", "another landmark"),
        (lambda d: d["physics"].update(ground_truth_hz=100), "physics.ground_truth_hz", "divide"),
    ],
)
def test_validation_names_the_field(raw: dict, edit, field: str, words: str) -> None:
    data = copy.deepcopy(raw)
    edit(data)
    msg = _error(data)
    assert msg.startswith(f"{field}: "), msg
    assert words in msg, msg


def test_unknown_scenario_and_bad_yaml(tmp_path) -> None:
    with pytest.raises(ConfigError, match="paper-experiment"):
        load_scenario("no-such-scenario")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nroom: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML at line"):
        load_scenario(bad)
    # a file path works as well as a packaged name
    good = tmp_path / "mine.yaml"
    good.write_text((SCENARIO_DIR / "bench-static.yaml").read_text())
    assert load_scenario(good).name == "bench-static"


def test_cli_reports_bad_scenario_in_one_line(tmp_path, raw: dict) -> None:
    data = copy.deepcopy(raw)
    data["room"]["width"] = "six"
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(data))
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run(
        [sys.executable, "-m", "dcl_hil", "emulate", str(path), "--duration", "1"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("pybullet build time")]
    assert lines == ["dcl-hil: error: room.width: 'six' (str) is not a number"]
    proc = subprocess.run(
        [sys.executable, "-m", "dcl_hil", "emulate", "--trial", "10"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "0..9" in proc.stderr
