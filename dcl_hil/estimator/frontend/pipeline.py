"""Scan -> cylinder detections: points, ABD, candidates, calibrated circle test, known-radius fit,
occlusion and near-wall screening, measurement covariance (reference §6).

The circle test is a conjunction of cheap, calibrated checks (reference §6.2–6.3): n ≥ n_min,
chord ≤ 2R + 3σ_r, known-radius residual RMS ≤ 2σ_r, Taubin radius in [R/2, 2R], IAV mean in
[75°, 170°] and std ≤ 40° (the σ_r = 2 cm calibration), and a line fit no better than the
circle. The same test runs on whole ABD segments and on runs found inside wall segments (a
cylinder merged into a wall, walls.py); the latter are always NEAR_WALL. Every rejected segment
is counted under the first check it failed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dcl_hil.estimator.frontend.abd import Segmentation, segment
from dcl_hil.estimator.frontend.circle import (
    centred_moments,
    fit_known_radius,
    inscribed_angle_stats,
    line_rms_from_moments,
    pad,
    taubin_from_moments,
)
from dcl_hil.estimator.frontend.config import FrontEndConfig
from dcl_hil.estimator.frontend.covariance import range_bearing, to_base_link
from dcl_hil.estimator.frontend.detection import Detection, DetectionStatus, ScanDetections
from dcl_hil.estimator.frontend.occlusion import occluded_ends
from dcl_hil.estimator.frontend.points import scan_points
from dcl_hil.estimator.frontend.walls import bulge_runs, clearance, end_arcs, on_straight_wall
from dcl_hil.samples import Scan

REJECT_REASONS = ("chord", "residual", "free_radius", "iav", "line")
_REJECT_KEYS = tuple(f"rejected_{r}" for r in REJECT_REASONS)
_STATUS_KEYS = {status: status.value for status in DetectionStatus}


@dataclass(frozen=True, slots=True)
class _Circles:
    """Circle-test results for every run: the first check that left no class (an index into
    `REJECT_REASONS`, -1 if the run passed), the best passing class's fit, the quality figures."""

    failed: np.ndarray
    cls: np.ndarray
    centre: np.ndarray
    info: np.ndarray
    rms: np.ndarray
    quality: dict[str, np.ndarray]


def _inverse(m: np.ndarray) -> np.ndarray:
    """Inverses of (n, 2, 2) matrices by the adjugate (np.linalg.inv's call costs more)."""
    a, b, c, d = m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1]
    det = a * d - b * c
    out = np.empty_like(m)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = d / det, -b / det, -c / det, a / det
    return out


class CylinderDetector:
    """Stateless per scan: `detect(scan)` returns every cylinder-like arc, fusable or not."""

    def __init__(self, config: FrontEndConfig | None = None) -> None:
        self.config = config or FrontEndConfig()
        self._radii = np.array([c.radius for c in self.config.cylinders])

    def detect(self, scan: Scan) -> ScanDetections:
        """Detect cylinders in one scan; see the module docstring for the steps.

        The runs inside wall segments (bulges, end arcs) only count in segments whose own
        circle test failed; they are found in every segment and tested in the same batch as
        the ABD segments, and the ones in accepted segments are dropped afterwards.
        """
        cfg = self.config
        pts = scan_points(scan, cfg.range_min, cfg.range_max)
        seg = segment(pts, cfg.abd_lambda, cfg.abd_sigma)
        n_seg = len(seg.start)
        counts = {"points": len(pts), "invalid": pts.n_beams - len(pts), "segments": n_seg}
        counts.update(dict.fromkeys(_REJECT_KEYS, 0))
        cand = self._candidates(seg, counts)
        none = np.zeros(n_seg, dtype=bool)
        bulge = bulge_runs(
            seg, none, cfg.max_radius, cfg.sigma_r, cfg.bump_min_sigma, cfg.n_min_classify
        )
        tail = end_arcs(seg, none, cfg.max_radius, cfg.n_min_classify)
        starts = np.concatenate((seg.start[cand], bulge[0], tail[0]))
        stops = np.concatenate((seg.stop[cand], bulge[1], tail[1]))
        found = self._circle_test(seg, starts, stops - starts)
        k = len(cand)
        failed = found.failed[:k]
        rejected = np.bincount(failed[failed >= 0], minlength=len(REJECT_REASONS)).tolist()
        for key, count in zip(_REJECT_KEYS, rejected, strict=True):
            counts[key] += count
        accepted = none.copy()
        accepted[cand[failed < 0]] = True
        start_occ, end_occ = occluded_ends(seg)
        runs = (np.arange(k, k + len(bulge[0])), np.arange(k + len(bulge[0]), len(starts)))
        merged = self._wall_runs(seg, found, accepted, starts, stops, runs, counts)
        own = np.flatnonzero(failed < 0)
        sel = np.concatenate((own, merged))
        occluded = np.zeros(len(sel), dtype=bool)
        occluded[: len(own)] = (start_occ | end_occ)[cand[own]]
        near_wall = np.arange(len(sel)) >= len(own)
        built = self._build(seg, found, sel, starts, stops - starts,
                            occluded, near_wall)  # fmt: skip
        detections = built[: len(own)]
        for d in built[len(own) :]:
            if all(np.hypot(*(d.centre - u.centre)) > d.radius for u in detections[len(own) :]):
                detections.append(d)  # a bulge and an end arc may find the same cylinder
        counts["detections"] = len(detections)
        tally = dict.fromkeys(_STATUS_KEYS, 0)
        for d in detections:
            tally[d.status] += 1
        counts.update({_STATUS_KEYS[status]: n for status, n in tally.items()})
        return ScanDetections(stamp=scan.stamp, detections=tuple(detections), counts=counts)

    def _candidates(self, seg: Segmentation, counts: dict[str, int]) -> np.ndarray:
        """ABD segments worth a circle fit: enough points, and a chord a cylinder can have (a
        cheap gate before any fit: walls are far longer than a cylinder's chord)."""
        cfg = self.config
        big = seg.length >= cfg.n_min_classify
        counts["rejected_few_points"] = int(np.count_nonzero(~big))
        last = seg.stop - 1
        chord = np.hypot(seg.x[last] - seg.x[seg.start], seg.y[last] - seg.y[seg.start])
        short = chord <= 2.0 * cfg.max_radius + cfg.chord_margin_sigma * cfg.sigma_r
        counts["rejected_chord"] = int(np.count_nonzero(big & ~short))
        return np.flatnonzero(big & short)

    def _wall_runs(
        self,
        seg: Segmentation,
        found: _Circles,
        accepted: np.ndarray,
        starts: np.ndarray,
        stops: np.ndarray,
        runs: tuple[np.ndarray, np.ndarray],
        counts: dict[str, int],
    ) -> np.ndarray:
        """The bulge and end-arc runs (`runs`: their indices into `starts`) that count: inside a
        segment that is no cylinder itself, on a straight wall, and passing the circle test."""
        cfg = self.config
        labels = seg.labels
        in_bulge, in_tail = (r[~accepted[labels[starts[r]]]] for r in runs)
        counts["bulge_runs"], counts["end_arcs"] = len(in_bulge), len(in_tail)
        merged = np.concatenate((in_bulge, in_tail))
        flank = 2 * (stops[merged] - starts[merged]).max(initial=0)
        wall = on_straight_wall(
            seg, starts[merged], stops[merged], flank, cfg.sigma_r, cfg.bump_min_sigma
        )
        counts["merged_off_wall"] = int(np.count_nonzero(~wall))
        merged = merged[wall]
        counts["merged_rejected"] = int(np.count_nonzero(found.failed[merged] >= 0))
        return merged[found.failed[merged] < 0]

    def _circle_test(self, seg: Segmentation, start: np.ndarray, length: np.ndarray) -> _Circles:
        """Known-radius fits against every class, then the calibrated checks (batched)."""
        cfg = self.config
        m = len(start)
        if m == 0:
            z = np.zeros(0, dtype=int)
            return _Circles(z, z, np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0), {})
        (xs, ys), mask = pad(np.array((seg.x, seg.y)), start, length)
        k = len(self._radii)
        centres, info, rms = fit_known_radius(
            np.repeat(xs, k, 0),
            np.repeat(ys, k, 0),
            np.repeat(mask, k, 0),
            np.tile(self._radii, m),
            cfg.gn_iterations,
        )
        centres, info, rms = centres.reshape(m, k, 2), info.reshape(m, k, 2, 2), rms.reshape(m, k)
        rows = np.arange(m)
        chord = np.hypot(xs[rows, length - 1] - xs[:, 0], ys[rows, length - 1] - ys[:, 0])
        moments = centred_moments(xs, ys, mask)
        _, _, free_r = taubin_from_moments(moments)
        iav_mean, iav_std = inscribed_angle_stats(xs, ys, mask)
        lrms = line_rms_from_moments(moments)
        radii = self._radii[None, :]
        lo, hi = np.radians(cfg.iav_mean_deg)
        iav_ok = (iav_mean >= lo) & (iav_mean <= hi) & (iav_std <= np.radians(cfg.iav_std_max_deg))
        checks = np.empty((len(REJECT_REASONS), *rms.shape), dtype=bool)  # REJECT_REASONS order
        np.less_equal(chord[:, None], 2.0 * radii + cfg.chord_margin_sigma * cfg.sigma_r, checks[0])
        np.less_equal(rms, cfg.residual_rms_max_sigma * cfg.sigma_r, checks[1])
        checks[2] = (free_r[:, None] >= cfg.free_radius_ratio[0] * radii) & (
            free_r[:, None] <= cfg.free_radius_ratio[1] * radii
        )
        checks[3] = iav_ok[:, None]
        np.greater_equal(lrms[:, None], cfg.line_ratio_min * rms, checks[4])
        # a run fails at the first check after which no class passes every check so far
        alive = np.logical_and.accumulate(checks, axis=0)
        passed = alive[-1]
        alive = alive.any(axis=2)
        failed = np.where(alive[-1], -1, np.argmin(alive, axis=0))
        best = np.argmin(np.where(passed, rms, np.inf), axis=1)
        quality = {
            "iav_mean": iav_mean,
            "iav_std": iav_std,
            "free_radius": free_r,
            "line_rms": lrms,
        }
        return _Circles(
            failed, best, centres[rows, best], info[rows, best], rms[rows, best], quality
        )

    def _build(
        self,
        seg: Segmentation,
        found: _Circles,
        sel: np.ndarray,
        start: np.ndarray,
        length: np.ndarray,
        occluded: np.ndarray,
        near_wall: np.ndarray,
    ) -> list[Detection]:
        """Covariance, base_link transform, (ρ, φ), status and time of the passing runs `sel`."""
        cfg = self.config
        if len(sel) == 0:
            return []
        cls = found.cls[sel]
        cov = cfg.sigma_r**2 * _inverse(found.info[sel])
        if cfg.occlusion == "inflate":
            cov = np.where(occluded[:, None, None], cov * cfg.occlusion_inflation, cov)
        radius = self._radii[cls]
        centre = found.centre[sel]
        clear = clearance(seg, centre, radius + 3.0 * cfg.sigma_r)
        c_base, cov_base = to_base_link(centre, cov, cfg.mount)
        rho, phi, rz = range_bearing(c_base, cov_base, cfg.r_extra)
        rho = rho + cfg.range_bias_gain * cfg.sigma_r**2 / radius
        c_base = np.empty((len(rho), 2))
        c_base[:, 0], c_base[:, 1] = rho * np.cos(phi), rho * np.sin(phi)
        n_points = length[sel]
        t_mid = seg.t[(start[sel] + n_points // 2) % len(seg.t)]
        fields = {
            "t": t_mid.tolist(),
            "range": rho.tolist(),
            "bearing": phi.tolist(),
            "R": list(rz),
            "centre": list(c_base),
            "centre_cov": list(cov_base),
            "cls": [cfg.cylinders[c].name for c in cls.tolist()],
            "radius": radius.tolist(),
            "n_points": n_points.tolist(),
            "rms": found.rms[sel].tolist(),
            "clearance": clear.tolist(),
        }
        fields.update({key: v[sel].tolist() for key, v in found.quality.items()})
        return self._detections(fields, near_wall, occluded)

    def _detections(
        self, fields: dict[str, list], near_wall: np.ndarray, occluded: np.ndarray
    ) -> list[Detection]:
        """One `Detection` per row of `fields` (a column per field), with its status."""
        out = []
        for j, row in enumerate(zip(*fields.values(), strict=True)):
            values = dict(zip(fields, row, strict=True))
            status = self._status(bool(near_wall[j]), bool(occluded[j]), values["clearance"])
            out.append(Detection(status=status, **values))
        return out

    def _status(self, near_wall: bool, occluded: bool, clearance: float) -> DetectionStatus:
        """NEAR_WALL (a merged run, or too close to other points), else occluded, else OK."""
        cfg = self.config
        if near_wall or clearance < cfg.near_wall_m:
            return DetectionStatus.NEAR_WALL
        if occluded:
            if cfg.occlusion == "inflate":
                return DetectionStatus.OCCLUDED_INFLATED
            return DetectionStatus.OCCLUDED
        return DetectionStatus.OK
