"""Start poses that overlap something, and keys given twice, are refused with the field named.

Before, a robot placed in a wall, in the partition, on a landmark, or on the other robot was
accepted and then pushed out by the physics on the first step; a repeated YAML key silently won.
"""

from __future__ import annotations

import copy

import pytest
import yaml

from dcl_hil._scenario_placement import MARGIN, half_extents
from dcl_hil.errors import ConfigError
from dcl_hil.scenario import SCENARIO_DIR, load_scenario, parse_scenario


@pytest.fixture(scope="module")
def raw() -> dict:
    return yaml.safe_load((SCENARIO_DIR / "paper-experiment.yaml").read_text())


def _refused(raw: dict, trial: int, robot: str, pose: list[float]) -> str:
    data = copy.deepcopy(raw)
    data["trials"][trial]["initial"][robot] = pose
    with pytest.raises(ConfigError) as info:
        parse_scenario(data)
    msg = str(info.value)
    assert msg.startswith(f"trials[{trial}].initial.{robot}: "), msg
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize(
    ("robot", "pose", "words"),
    [
        ("robot1", [0.15, 3.0, 0.0], "into a wall"),  # chassis half-length 0.18 > 0.15
        ("robot2", [5.9, 6.0, 1.5708], "into a wall"),
        ("robot1", [3.0, 3.5, 0.0], "into room.obstacles[0]"),  # the partition's centre
        ("robot2", [3.0, 3.3, 0.0], "into room.obstacles[0]"),  # overlapping its south face
        ("robot1", [1.0, 1.0, 0.0], "onto landmark 1"),
        ("robot2", [1.2, 1.2, 0.7], "onto landmark 1"),
    ],
)
def test_start_pose_overlapping_the_room_is_refused(raw, robot, pose, words) -> None:
    assert words in _refused(raw, 3, robot, pose)


def test_two_robots_at_one_pose_are_refused(raw) -> None:
    first = raw["trials"][0]["initial"]["robot1"]
    assert "onto robot1's start pose" in _refused(raw, 0, "robot2", list(first))
    x, y, _ = first
    assert "onto robot1" in _refused(raw, 0, "robot2", [x + 0.3, y, 1.5])  # footprints 0.36 wide


def test_clear_start_poses_are_accepted(raw) -> None:
    """Just beyond contact (+ margin) is fine; a heading turns the footprint with it."""
    s = load_scenario("paper-experiment")
    hx, hy = half_extents(s.robots[0])
    data = copy.deepcopy(raw)
    data["trials"][0]["initial"]["robot1"] = [hx + MARGIN + 1e-3, 3.0, 0.0]
    data["trials"][0]["initial"]["robot2"] = [4.0, 0.3 - hy + hx + 1e-3 + MARGIN, 1.5708]
    parse_scenario(data)
    data["trials"][0]["initial"]["robot1"] = [hx + MARGIN + 1e-3, 3.0, 1.5708]  # hy > hx
    with pytest.raises(ConfigError, match="into a wall"):
        parse_scenario(data)


def test_a_key_given_twice_is_refused_with_its_path_and_lines(tmp_path) -> None:
    text = (SCENARIO_DIR / "bench-static.yaml").read_text()
    assert "protocol: {trials: 1, steps: 60," in text
    path = tmp_path / "twice.yaml"
    path.write_text(text.replace("steps: 60,", "steps: 60, steps: 6000,"))
    with pytest.raises(ConfigError, match=r"^protocol\.steps: is given twice .*line"):
        load_scenario(path)
    path.write_text(text + "protocol: {trials: 1, steps: 5, step: 0.1}\n")
    n = text.count("\n")
    with pytest.raises(
        ConfigError, match=rf"^protocol: is given twice .*\(lines \d+ and {n + 1}\)"
    ):
        load_scenario(path)
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("  - name: robot2"))
    lines.insert(k + 1, "    name: robot3")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"^robots\[1\]\.name: is given twice"):
        load_scenario(path)


def test_merge_keys_and_aliases_are_not_duplicates(tmp_path) -> None:
    """`<<: *base` then an override is YAML's way to reuse a block, not a repeated key."""
    text = (SCENARIO_DIR / "bench-static.yaml").read_text()
    old = "protocol: {trials: 1, steps: 60, step: 0.1, seed: 0}"
    assert old in text
    path = tmp_path / "merge.yaml"
    path.write_text(
        text.replace(old, "base: &p {trials: 1, steps: 60, step: 0.1, seed: 0}\n").replace(
            "\ntrials:", "\nprotocol: {<<: *p, steps: 70}\ntrials:"
        )
    )
    with pytest.raises(ConfigError, match=r"^base: unknown key"):  # merged fine, then `base` extra
        load_scenario(path)
    bomb = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [{', '.join([f'*{p}'] * 10)}]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)
    )
    path.write_text(bomb + "name: 1\n")  # 10⁹ leaves by reference: checked once per node
    with pytest.raises(ConfigError, match=r"^name: 1 \(int\) is not a string"):
        load_scenario(path)
