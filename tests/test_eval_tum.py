"""TUM export: exactly the format evo's file_interface reads."""

from __future__ import annotations

import numpy as np
import pytest

from dcl_hil.eval.errors import OutputExistsError
from dcl_hil.eval.tum import tum_name, tum_text, write_tum, write_tum_set


def test_tum_lines_have_8_columns_and_planar_quaternions(tmp_path) -> None:
    t = np.array([0.0, 0.1666666667, 1.5])
    pose = np.array([[1.0, 2.0, 0.0], [1.5, -2.0, np.pi / 2], [0.0, 0.0, -3.0]])
    path = write_tum(tmp_path / "a.tum", t, pose, comment="robot1 DCL")
    text = path.read_text()
    rows = [ln for ln in text.splitlines() if not ln.startswith("#")]
    assert text.splitlines()[0] == "# robot1 DCL"
    assert len(rows) == 3
    for ln in rows:
        assert ln == ln.strip() and "  " not in ln
        assert len(ln.split(" ")) == 8
        assert len(ln.split(" ")[0].split(".")[1]) >= 6
    data = np.loadtxt(path, comments="#")
    np.testing.assert_allclose(data[:, 0], t, atol=1e-9)
    np.testing.assert_allclose(data[:, 1:3], pose[:, :2])
    np.testing.assert_array_equal(data[:, [3, 4, 5]], 0.0)
    np.testing.assert_allclose(2 * np.arctan2(data[:, 6], data[:, 7]), pose[:, 2], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(data[:, 4:], axis=1), 1.0)


def test_refuses_overwrite_bad_shapes_and_unsorted() -> None:
    with pytest.raises(ValueError, match="shape"):
        tum_text(np.zeros(2), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="non-decreasing"):
        tum_text(np.array([1.0, 0.0]), np.zeros((2, 3)))


def test_set_names_and_no_overwrite(tmp_path) -> None:
    traj = (np.arange(3.0), np.zeros((3, 3)))
    paths = write_tum_set(tmp_path / "tum", {(1, "gt"): traj, (1, "DCL-LM"): traj})
    assert sorted(p.name for p in paths) == ["robot1_dcl_lm.tum", "robot1_gt.tum"]
    assert tum_name(2, "CCL") == "robot2_ccl.tum"
    with pytest.raises(OutputExistsError, match="never overwritten"):
        write_tum_set(tmp_path / "tum", {(1, "gt"): traj})
