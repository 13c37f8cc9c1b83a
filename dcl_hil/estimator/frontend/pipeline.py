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
    fit_known_radius,
    fit_taubin,
    inscribed_angle_stats,
    line_rms,
    pad,
)
from dcl_hil.estimator.frontend.config import FrontEndConfig
from dcl_hil.estimator.frontend.covariance import range_bearing, to_base_link
from dcl_hil.estimator.frontend.detection import Detection, DetectionStatus, ScanDetections
from dcl_hil.estimator.frontend.occlusion import occluded_ends
from dcl_hil.estimator.frontend.points import scan_points
from dcl_hil.estimator.frontend.walls import bulge_runs, clearance, end_arcs, on_straight_wall
from dcl_hil.samples import Scan

REJECT_REASONS = ("chord", "residual", "free_radius", "iav", "line")


@dataclass(frozen=True, slots=True)
class _Circles:
    """Runs that passed the circle test, with the best class's fit and the quality figures."""

    start: np.ndarray
    length: np.ndarray
    cls: np.ndarray
    centre: np.ndarray
    info: np.ndarray
    rms: np.ndarray
    quality: dict[str, np.ndarray]
    index: np.ndarray  # position of each passing run in the input runs


class CylinderDetector:
    """Stateless per scan: `detect(scan)` returns every cylinder-like arc, fusable or not."""

    def __init__(self, config: FrontEndConfig | None = None) -> None:
        self.config = config or FrontEndConfig()
        self._radii = np.array([c.radius for c in self.config.cylinders])

    def detect(self, scan: Scan) -> ScanDetections:
        """Detect cylinders in one scan; see the module docstring for the steps."""
        cfg = self.config
        pts = scan_points(scan, cfg.range_min, cfg.range_max)
        seg = segment(pts, cfg.abd_lambda, cfg.abd_sigma)
        counts = {"points": len(pts), "invalid": pts.n_beams - len(pts), "segments": len(seg.start)}
        counts.update({f"rejected_{r}": 0 for r in REJECT_REASONS})
        big = seg.length >= cfg.n_min_classify
        counts["rejected_few_points"] = int(np.count_nonzero(~big))
        # cheap gate before any fit: walls are far longer than a cylinder's chord
        last = seg.stop - 1
        chord = np.hypot(seg.x[last] - seg.x[seg.start], seg.y[last] - seg.y[seg.start])
        short = chord <= 2.0 * cfg.max_radius + cfg.chord_margin_sigma * cfg.sigma_r
        counts["rejected_chord"] = int(np.count_nonzero(big & ~short))
        cand = np.flatnonzero(big & short)
        found = self._circle_test(seg, seg.start[cand], seg.length[cand], counts)
        accepted = np.zeros(len(seg.start), dtype=bool)
        accepted[cand[found.index]] = True
        start_occ, end_occ = occluded_ends(seg)
        occluded = (start_occ | end_occ)[cand[found.index]]
        detections = self._build(seg, found, occluded, near_wall=False)
        detections.extend(self._merged(seg, accepted, counts))
        counts["detections"] = len(detections)
        for status in DetectionStatus:
            counts[status.value] = sum(d.status is status for d in detections)
        return ScanDetections(stamp=scan.stamp, detections=tuple(detections), counts=counts)

    def _circle_test(
        self, seg: Segmentation, start: np.ndarray, length: np.ndarray, counts: dict[str, int]
    ) -> _Circles:
        """Known-radius fits against every class, then the calibrated checks (batched)."""
        cfg = self.config
        m, k = len(start), len(self._radii)
        if m == 0:
            z = np.zeros(0, dtype=int)
            return _Circles(z, z, z, np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0), {}, z)
        xs, mask = pad(seg.x, start, length)
        ys, _ = pad(seg.y, start, length)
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
        _, free_r = fit_taubin(xs, ys, mask)
        iav_mean, iav_std = inscribed_angle_stats(xs, ys, mask)
        lrms = line_rms(xs, ys, mask)
        radii = self._radii[None, :]
        lo, hi = np.radians(cfg.iav_mean_deg)
        iav_ok = (iav_mean >= lo) & (iav_mean <= hi) & (iav_std <= np.radians(cfg.iav_std_max_deg))
        checks = {
            "chord": chord[:, None] <= 2.0 * radii + cfg.chord_margin_sigma * cfg.sigma_r,
            "residual": rms <= cfg.residual_rms_max_sigma * cfg.sigma_r,
            "free_radius": (free_r[:, None] >= cfg.free_radius_ratio[0] * radii)
            & (free_r[:, None] <= cfg.free_radius_ratio[1] * radii),
            "iav": np.broadcast_to(iav_ok[:, None], rms.shape),
            "line": lrms[:, None] >= cfg.line_ratio_min * rms,
        }
        passed = np.ones(rms.shape, dtype=bool)
        for reason in REJECT_REASONS:
            fails = passed.any(1) & ~(passed & checks[reason]).any(1)
            counts[f"rejected_{reason}"] += int(np.count_nonzero(fails))
            passed &= checks[reason]
        sel = np.flatnonzero(passed.any(1))
        best = np.argmin(np.where(passed, rms, np.inf), axis=1)[sel]
        quality = {
            "iav_mean": iav_mean,
            "iav_std": iav_std,
            "free_radius": free_r,
            "line_rms": lrms,
        }
        return _Circles(
            start[sel],
            length[sel],
            best,
            centres[sel, best],
            info[sel, best],
            rms[sel, best],
            {key: v[sel] for key, v in quality.items()},
            sel,
        )

    def _merged(
        self, seg: Segmentation, accepted: np.ndarray, counts: dict[str, int]
    ) -> list[Detection]:
        """Cylinders ABD merged into a wall: always NEAR_WALL (reported, never fused)."""
        cfg = self.config
        start, stop = bulge_runs(
            seg, accepted, cfg.max_radius, cfg.sigma_r, cfg.bump_min_sigma, cfg.n_min_classify
        )
        tail_start, tail_stop = end_arcs(seg, accepted, cfg.max_radius, cfg.n_min_classify)
        counts["bulge_runs"], counts["end_arcs"] = len(start), len(tail_start)
        start, stop = np.concatenate((start, tail_start)), np.concatenate((stop, tail_stop))
        flank = 2 * (stop - start).max(initial=0)
        wall = on_straight_wall(seg, start, stop, flank, cfg.sigma_r, cfg.bump_min_sigma)
        counts["merged_off_wall"] = int(np.count_nonzero(~wall))
        start, stop = start[wall], stop[wall]
        scratch = {f"rejected_{r}": 0 for r in REJECT_REASONS}
        found = self._circle_test(seg, start, stop - start, scratch)
        counts["merged_rejected"] = sum(scratch.values())
        unique: list[Detection] = []
        for d in self._build(seg, found, np.zeros(len(found.start), dtype=bool), near_wall=True):
            if all(np.hypot(*(d.centre - u.centre)) > d.radius for u in unique):
                unique.append(d)  # a bulge and an end arc may find the same cylinder
        return unique

    def _build(
        self, seg: Segmentation, found: _Circles, occluded: np.ndarray, near_wall: bool
    ) -> list[Detection]:
        """Covariance, base_link transform, (ρ, φ), status and time of each passing run."""
        cfg = self.config
        if len(found.start) == 0:
            return []
        cov = cfg.sigma_r**2 * np.linalg.inv(found.info)
        if cfg.occlusion == "inflate":
            cov = np.where(occluded[:, None, None], cov * cfg.occlusion_inflation, cov)
        radius = self._radii[found.cls]
        clear = clearance(seg, found.centre, radius + 3.0 * cfg.sigma_r)
        c_base, cov_base = to_base_link(found.centre, cov, cfg.mount)
        rho, phi, rz = range_bearing(c_base, cov_base, cfg.r_extra)
        rho = rho + cfg.range_bias_gain * cfg.sigma_r**2 / radius
        c_base = rho[:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
        t_mid = seg.t[(found.start + found.length // 2) % len(seg.t)]
        out = []
        for j in range(len(found.start)):
            if near_wall or clear[j] < cfg.near_wall_m:
                status = DetectionStatus.NEAR_WALL
            elif occluded[j]:
                status = (
                    DetectionStatus.OCCLUDED_INFLATED
                    if cfg.occlusion == "inflate"
                    else DetectionStatus.OCCLUDED
                )
            else:
                status = DetectionStatus.OK
            out.append(
                Detection(
                    t=float(t_mid[j]),
                    range=float(rho[j]),
                    bearing=float(phi[j]),
                    R=rz[j],
                    centre=c_base[j],
                    centre_cov=cov_base[j],
                    cls=cfg.cylinders[found.cls[j]].name,
                    radius=float(radius[j]),
                    status=status,
                    n_points=int(found.length[j]),
                    rms=float(found.rms[j]),
                    clearance=float(clear[j]),
                    **{key: float(v[j]) for key, v in found.quality.items()},
                )
            )
        return out
