"""Every size and count in a scenario is bounded, and every bad file is a one-line error.

Before, a non-UTF-8 file was a traceback, `ground_truth_hz: 1e-320` an `OverflowError`, and a
billion steps, a huge step, 100 000 trials or 100 000 landmarks were accepted and then ran
without bound (the landmarks failing inside PyBullet after a minute at 3.5 GB).
"""

from __future__ import annotations

import copy
import subprocess
import sys

import pytest
import yaml

from dcl_hil._scenario_yaml import MAX_FILE_BYTES
from dcl_hil.errors import ConfigError
from dcl_hil.scenario import SCENARIO_DIR, load_scenario, parse_scenario
from tests.conftest import REPO


@pytest.fixture(scope="module")
def raw() -> dict:
    return yaml.safe_load((SCENARIO_DIR / "bench-static.yaml").read_text())


def _error(data: dict) -> str:
    with pytest.raises(ConfigError) as info:
        parse_scenario(data)
    msg = str(info.value)
    assert "\n" not in msg and len(msg) < 300, msg
    return msg


def _trials(d: dict, n: int) -> None:
    d["protocol"]["trials"] = n
    d["trials"] = d["trials"] * n


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda d: d["physics"].update(ground_truth_hz=1e-320), "physics.ground_truth_hz", ">="),
        (lambda d: d["physics"].update(ground_truth_hz=480), "physics.ground_truth_hz", "divide"),
        (lambda d: d["physics"].update(solver_iterations=10**9), "physics.solver_iterations",
         "maximum 1000"),
        (lambda d: d["protocol"].update(steps=10**9), "protocol.steps", "maximum 100000"),
        (lambda d: d["protocol"].update(step=1e9), "protocol.step", "<= 60"),
        (lambda d: d["protocol"].update(steps=100_000, step=1.0), "protocol.steps", "3600 s"),
        (lambda d: _trials(d, 100_000), "protocol.trials", "maximum 1000"),
        (lambda d: d["protocol"].update(trials=10**400), "protocol.trials", "maximum"),
        (lambda d: d["room"].update(width=10**400), "room.width", "too large"),
        (lambda d: d.update(landmarks=[{"id": i, "x": 1, "y": 1, "diameter": 0.1}
                                       for i in range(100_000)]), "landmarks", "at most 1000"),
        (lambda d: d["landmarks"][0].update(id=70_000), "landmarks[0].id", "maximum 65535"),
        (lambda d: d["room"].update(obstacles=[{"x": 1, "y": 1, "size_x": 0.1, "size_y": 0.1}]
                                    * 1001), "room.obstacles", "at most 1000"),
        (lambda d: d.update(robots=d["robots"] * 9), "robots", "at most 16"),
        (lambda d: d["robots"][0]["chassis"].update(mass=1e9), "robots[0].chassis.mass", "<="),
        (lambda d: d["robots"][0].update(name="../../etc"), "robots[0].name", "letters"),
        (lambda d: d.update(name="a/b"), "name", "letters"),
        (lambda d: d["trials"][0].setdefault("motion", {}).update(robot1=[[1, 0.1, 0]] * 10_001),
         "trials[0].motion.robot1", "at most 10000"),
        (lambda d: d["trials"][0].setdefault("motion", {}).update(robot1=[[1e9, 0.1, 0.0]]),
         "trials[0].motion.robot1[0][0]", "<= 3600"),
        (lambda d: d.setdefault("link", {}).update(latency=1e9), "link.latency", "<= 60"),
        (lambda d: d.setdefault("link", {}).update(outages=[[0, 1]] * 10_001), "link.outages",
         "at most 10000"),
        (lambda d: d["protocol"].update(seed=2**64), "protocol.seed", "maximum"),
        (lambda d: d["lidar"].update(range_sigma=1e9), "lidar.range_sigma", "<= 1"),
    ],
)  # fmt: skip
def test_sizes_and_counts_are_bounded(raw: dict, edit, field: str, words: str) -> None:
    data = copy.deepcopy(raw)
    edit(data)
    msg = _error(data)
    assert msg.startswith(f"{field}: "), msg
    assert words in msg, msg


def test_yaml_1_2_exponents_are_numbers_and_checked(tmp_path) -> None:
    """`step: 1e9` is a number (YAML 1.1 read it as the string '1e9'), refused as too large."""
    text = (SCENARIO_DIR / "bench-static.yaml").read_text()
    assert "step: 0.1," in text
    path = tmp_path / "big-step.yaml"
    path.write_text(text.replace("step: 0.1,", "step: 1e9,"))
    with pytest.raises(ConfigError, match=r"^protocol\.step: 1000000000\.0 must be <= 60"):
        load_scenario(path)
    path.write_text(text.replace("step: 0.1,", "step: 1e-1,"))
    assert load_scenario(path).protocol.step == 0.1


def test_unreadable_files_are_one_line_errors(tmp_path) -> None:
    text = (SCENARIO_DIR / "bench-static.yaml").read_text()
    latin1 = tmp_path / "latin1.yaml"
    latin1.write_bytes(text.encode() + "# caf\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"^scenario: .* is not UTF-8 text \(byte 0xE9 at offset"):
        load_scenario(latin1)
    deep = tmp_path / "deep.yaml"
    blocks = "".join(f"\n{' ' * k}a:" for k in range(1, 100))
    for nested in (" " + "[" * 500_000 + "]" * 500_000, blocks):
        deep.write_text("name: x\nroom:" + nested + "\n")  # minutes before: quadratic in depth
        with pytest.raises(ConfigError, match=r"^scenario: .*not valid YAML at line .* nested"):
            load_scenario(deep)
    big = tmp_path / "big.yaml"
    big.write_text(text + ("#" * 99 + "\n") * (MAX_FILE_BYTES // 100 + 1))
    with pytest.raises(ConfigError, match=r"^scenario: .*larger than 8 MiB"):
        load_scenario(big)
    nul = tmp_path / "nul.yaml"
    nul.write_text(text + "x: \x00\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(nul)
    assert "\n" not in str(info.value) and "not valid YAML" in str(info.value)


def test_cli_non_utf8_scenario_exits_2_in_one_line(tmp_path) -> None:
    path = tmp_path / "latin1.yaml"
    path.write_bytes(b"name: caf\xe9\n")
    proc = subprocess.run(
        [sys.executable, "-m", "dcl_hil", "run", str(path), "--out", str(tmp_path / "out")],
        cwd=REPO, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("pybullet build time")]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "is not UTF-8 text (byte 0xE9 at offset 9)" in lines[0], lines
    assert not (tmp_path / "out").exists()
