"""TUM trajectory files for `evo` (ros-outputs.md §8).

One pose per line, `timestamp tx ty tz qx qy qz qw`, space-separated, 8 columns, no trailing space,
`#` comments. Planar: tz = qx = qy = 0, qz = sin(θ/2), qw = cos(θ/2). Stamps in seconds with 9
decimals (exact to the nanosecond stamps of the bag; evo needs ≥ 6). Files are never overwritten.

Compare without alignment, e.g. `evo_ape tum robot1_gt.tum robot1_dcl.tum -r trans_part
--t_max_diff 0.06` (no `-a`/`-s`: everything is in `map`, alignment would hide the global error).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from dcl_hil.eval.errors import OutputExistsError

_ROW = " ".join(["%.9f"] * 8)  # one format per line: the same text as each value's f"{v:.9f}"


def tum_text(t: np.ndarray, pose: np.ndarray, comment: str | None = None) -> str:
    """The TUM lines for stamps t (K,) [s] and planar poses (K, 3) = x, y, θ."""
    t = np.asarray(t, dtype=float)
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (len(t), 3):
        raise ValueError(f"pose must have shape ({len(t)}, 3), got {pose.shape}")
    if len(t) > 1 and np.any(np.diff(t) < 0):
        raise ValueError("stamps must be non-decreasing for evo's association")
    half = pose[:, 2] / 2.0
    cols = np.column_stack(
        [t, pose[:, 0], pose[:, 1], np.zeros(len(t)), np.zeros(len(t)), np.zeros(len(t)),
         np.sin(half), np.cos(half)]
    )  # fmt: skip
    lines = [f"# {line}" for line in (comment or "").splitlines()]
    lines.append("# timestamp tx ty tz qx qy qz qw")
    lines += [_ROW % row for row in map(tuple, cols.tolist())]
    return "\n".join(lines) + "\n"


def write_tum(
    path: str | Path, t: np.ndarray, pose: np.ndarray, comment: str | None = None
) -> Path:
    path = Path(path)
    text = tum_text(t, pose, comment)
    try:
        with path.open("x", encoding="ascii") as f:
            f.write(text)
    except FileExistsError as exc:
        raise OutputExistsError(f"{path}: exists already; TUM files are never overwritten") from exc
    return path


def tum_name(robot: int, method: str) -> str:
    """`robot1_dcl_lm.tum`; ground truth is method "gt"."""
    return f"robot{robot}_{method.lower().replace('-', '_')}.tum"


def write_tum_set(
    out_dir: str | Path,
    trajectories: Mapping[tuple[int, str], tuple[np.ndarray, np.ndarray]],
) -> list[Path]:
    """One file per (robot, method) → (t, pose), in `out_dir` (created if missing)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [
        write_tum(out / tum_name(r, m), t, pose, comment=f"robot{r} {m}, frame map")
        for (r, m), (t, pose) in sorted(trajectories.items())
    ]
