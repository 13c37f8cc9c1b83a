"""UTIAS MRCLAM loader (Leung et al., IJRR 2011) for the original file layout (estimation.md §9).

Reads one sub-dataset directory: `Barcodes.dat`, `Landmark_Groundtruth.dat` and, per robot N,
`RobotN_Odometry.dat`, `RobotN_Measurement.dat`, `RobotN_Groundtruth.dat`, each plain or `.gz`.
Columns are split on whitespace after the 4 `#` header lines. The measurement column is a
*barcode*, mapped to a subject with the dataset's own `Barcodes.dat` (robots are subjects 1–5,
landmarks 6–20); unknown barcodes and self-observations are dropped and counted.

`events()` turns the data into estimator events over a time window:
- odometry rows are velocity *commands*, held zero-order; a command older than `stale_after`
  (1.5 s) is zeroed by an inserted zero command (gaps reach ~1 s in dataset 6); the command
  in force at the window start is inserted at the start;
- events are ordered by time, then odometry before measurements, then robot order, then file
  order (the reference protocol of §9.6), and measurements are applied at their own stamps.
"""

from __future__ import annotations

import gzip
import pathlib
from dataclasses import dataclass, field, replace

import numpy as np

from dcl_hil.errors import DclHilError
from dcl_hil.estimator.events import LandmarkObservation, OdometryInput, RobotObservation

ROBOTS = (1, 2, 3, 4, 5)


class DatasetError(DclHilError):
    """A dataset directory or file is missing or malformed."""


@dataclass
class RobotData:
    odometry: np.ndarray  # (n, 3): t, v, ω
    measurements: np.ndarray  # (n, 4): t, subject, range, bearing (barcodes already mapped)
    groundtruth: np.ndarray  # (n, 4): t, x, y, θ


@dataclass
class MrclamDataset:
    path: pathlib.Path
    robots: dict[int, RobotData]
    landmarks: dict[int, tuple[float, float]]
    barcodes: dict[int, int]  # barcode → subject
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def common_span(self) -> tuple[float, float]:
        """[latest ground-truth start, earliest ground-truth end] over all robots."""
        starts = [r.groundtruth[0, 0] for r in self.robots.values()]
        ends = [r.groundtruth[-1, 0] for r in self.robots.values()]
        return float(max(starts)), float(min(ends))


def _open(directory: pathlib.Path, stem: str) -> pathlib.Path:
    for name in (f"{stem}.dat", f"{stem}.dat.gz"):
        if (directory / name).is_file():
            return directory / name
    raise DatasetError(f"{directory}: neither {stem}.dat nor {stem}.dat.gz exists")


def _table(path: pathlib.Path, columns: int) -> np.ndarray:
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt") as f:
            data = np.loadtxt(f, comments="#", ndmin=2)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot parse as a whitespace table ({exc})") from exc
    if data.size == 0:
        return np.zeros((0, columns))
    if data.shape[1] != columns:
        raise DatasetError(f"{path}: {data.shape[1]} columns, expected {columns}")
    return data


def load(directory: str | pathlib.Path) -> MrclamDataset:
    directory = pathlib.Path(directory)
    if not directory.is_dir():
        raise DatasetError(f"{directory}: not a directory (expected an MRCLAM_DatasetN folder)")
    barcodes = {int(b): int(s) for s, b in _table(_open(directory, "Barcodes"), 2)}
    landmarks = {
        int(row[0]): (float(row[1]), float(row[2]))
        for row in _table(_open(directory, "Landmark_Groundtruth"), 5)
    }
    counts = {"unknown_barcode": 0, "self_observation": 0, "duplicate_odometry_stamps": 0}
    robots = {}
    for n in ROBOTS:
        odo = _table(_open(directory, f"Robot{n}_Odometry"), 3)
        meas = _table(_open(directory, f"Robot{n}_Measurement"), 4)
        gt = _table(_open(directory, f"Robot{n}_Groundtruth"), 4)
        counts["duplicate_odometry_stamps"] += int(np.sum(np.diff(odo[:, 0]) <= 0))
        subject = np.array([barcodes.get(int(b), -1) for b in meas[:, 1]])
        unknown = subject < 0
        own = subject == n
        counts["unknown_barcode"] += int(unknown.sum())
        counts["self_observation"] += int(own.sum())
        keep = ~(unknown | own)
        meas = np.column_stack([meas[keep, 0], subject[keep], meas[keep, 2], meas[keep, 3]])
        robots[n] = RobotData(odo, meas, gt)
    return MrclamDataset(directory, robots, landmarks, barcodes, counts)


def commands(odo: np.ndarray, t0: float, t1: float, stale_after: float) -> list[tuple]:
    """(t, v, ω) inputs within [t0, t1]: held command at t0, zero after stale gaps."""
    t, v, w = odo[:, 0], odo[:, 1], odo[:, 2]
    k = int(np.searchsorted(t, t0, side="right")) - 1
    out = []
    if k >= 0 and t0 - t[k] <= stale_after:
        out.append((t0, float(v[k]), float(w[k])))
    else:
        out.append((t0, 0.0, 0.0))
    inside = np.nonzero((t > t0) & (t <= t1))[0]
    for a, b in zip(inside, [*inside[1:], None], strict=True):
        out.append((float(t[a]), float(v[a]), float(w[a])))
        t_next = t[b] if b is not None else t1
        if t_next - t[a] > stale_after and t[a] + stale_after <= t1:
            out.append((float(t[a] + stale_after), 0.0, 0.0))
    return out


def events(
    data: MrclamDataset,
    t0: float,
    t1: float,
    R_landmark,
    R_robot,
    stale_after: float = 1.5,
) -> list:
    """Estimator events of all robots with t in [t0, t1], in processing order (module doc).

    `R_landmark`, `R_robot`: a 2×2 covariance, or a function of the measured range returning one.
    """
    R_lm = R_landmark if callable(R_landmark) else (lambda _rng, R=R_landmark: R)
    R_rb = R_robot if callable(R_robot) else (lambda _rng, R=R_robot: R)
    keyed = []
    for n, rd in data.robots.items():
        for idx, (t, v, w) in enumerate(commands(rd.odometry, t0, t1, stale_after)):
            keyed.append(((t, 0, n, idx), OdometryInput(n, t, v, w)))
        m = rd.measurements
        inside = np.nonzero((m[:, 0] >= t0) & (m[:, 0] <= t1))[0]
        for idx in inside:
            t, subject, rng, bearing = m[idx]
            subject = int(subject)
            t, rng, bearing = float(t), float(rng), float(bearing)
            if subject in data.robots:
                ev = RobotObservation(n, subject, t, rng, bearing, R_rb(rng))
            else:
                ev = LandmarkObservation(n, t, subject, rng, bearing, R_lm(rng))
            keyed.append(((float(t), 1, n, int(idx)), ev))
    keyed.sort(key=lambda item: item[0])
    return [ev for _, ev in keyed]


def retimed(data: MrclamDataset, command_lag: float, camera_latency: float) -> MrclamDataset:
    """A copy of `data` whose command stamps are moved `command_lag` s later (when the motion they
    cause happens) and whose measurement stamps are moved `camera_latency` s earlier (when the
    image was taken); ground truth is the reference clock and stays as it is."""
    if command_lag == 0.0 and camera_latency == 0.0:
        return data
    robots = {}
    for n, rd in data.robots.items():
        odo, m = rd.odometry.copy(), rd.measurements.copy()
        odo[:, 0] += command_lag
        m[:, 0] -= camera_latency
        robots[n] = RobotData(odo, m, rd.groundtruth)
    return replace(data, robots=robots)


def groundtruth_at(
    rd: RobotData, t: np.ndarray, max_gap: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth poses at times t (linear; heading through the unwrapped angle) and a mask of
    times inside the record that do not fall in a ground-truth dropout longer than `max_gap`."""
    gt = rd.groundtruth
    tt = gt[:, 0]
    theta = np.unwrap(gt[:, 3])
    pose = np.column_stack(
        [np.interp(t, tt, gt[:, 1]), np.interp(t, tt, gt[:, 2]), np.interp(t, tt, theta)]
    )
    k = np.clip(np.searchsorted(tt, t), 1, len(tt) - 1)
    mask = (t >= tt[0]) & (t <= tt[-1]) & (tt[k] - tt[k - 1] <= max_gap)
    return pose, mask
