"""Scan -> cylinder detections: points, ABD, candidates, calibrated circle test, known-radius fit,
occlusion and near-wall screening, measurement covariance (reference §6).

The circle test is a conjunction of cheap, calibrated checks (reference §6.2–6.3): n ≥ n_min,
chord ≤ 2R + 3σ_r, known-radius residual RMS ≤ 2σ_r, Taubin radius in [R/2, 2R], IAV mean in
[75°, 170°] and std ≤ 40° (the σ_r = 2 cm calibration), and a line fit worse than the circle.
Every rejected segment is counted under the first check it failed.
"""

from __future__ import annotations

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
from dcl_hil.estimator.frontend.walls import bulge_runs, clearance
from dcl_hil.samples import Scan

REJECT_REASONS = ("chord", "residual", "free_radius", "iav", "line")


class CylinderDetector:
    """Stateless per scan: `detect(scan)` returns every cylinder-like arc, fusable or not."""

    def __init__(self, config: FrontEndConfig | None = None) -> None:
        self.config = config or FrontEndConfig()
        self._radii = np.array([c.radius for c in self.config.cylinders])

    def detect(self, scan: Scan) -> ScanDetections:
        cfg = self.config
        pts = scan_points(scan, cfg.range_min, cfg.range_max)
        seg = segment(pts, cfg.abd_lambda, cfg.abd_sigma)
        counts = {"points": len(pts), "invalid": pts.n_beams - len(pts), "segments": len(seg.start)}
        counts.update({f"rejected_{r}": 0 for r in REJECT_REASONS})
        n = seg.length
        big = n >= cfg.n_min_classify
        counts["rejected_few_points"] = int(np.count_nonzero(~big & (n >= cfg.n_min_fit)))
        cand = np.flatnonzero(big)
        detections: list[Detection] = []
        accepted = np.zeros(len(seg.start), dtype=bool)
        if len(cand):
            found = self._classify(seg, cand, counts)
            for s, det in found:
                accepted[s] = True
                detections.append(det)
        detections.extend(self._merged(seg, accepted, counts))
        counts["detections"] = len(detections)
        for status in DetectionStatus:
            counts[status.value] = sum(d.status is status for d in detections)
        return ScanDetections(stamp=scan.stamp, detections=tuple(detections), counts=counts)

    def _fits(self, seg: Segmentation, start: np.ndarray, length: np.ndarray):
        """Known-radius fits of every run for every class: xs, ys, mask, centres, info, rms."""
        xs, mask = pad(seg.x, start, length)
        ys, _ = pad(seg.y, start, length)
        k = len(self._radii)
        rep = (np.repeat(xs, k, 0), np.repeat(ys, k, 0), np.repeat(mask, k, 0))
        radii = np.tile(self._radii, len(start))
        centres, info, rms = fit_known_radius(*rep, radii, self.config.gn_iterations)
        m = len(start)
        return xs, ys, mask, centres.reshape(m, k, 2), info.reshape(m, k, 2, 2), rms.reshape(m, k)

    def _classify(self, seg: Segmentation, cand: np.ndarray, counts: dict[str, int]):
        cfg = self.config
        start, length = seg.start[cand], seg.length[cand]
        xs, ys, mask, centres, info, rms = self._fits(seg, start, length)
        rows = np.arange(len(cand))
        last = length - 1
        chord = np.hypot(xs[rows, last] - xs[:, 0], ys[rows, last] - ys[:, 0])
        _, free_r = fit_taubin(xs, ys, mask)
        iav_mean, iav_std = inscribed_angle_stats(xs, ys, mask)
        lrms = line_rms(xs, ys, mask)
        radii = self._radii[None, :]
        lo, hi = np.radians(cfg.iav_mean_deg)
        checks = {
            "chord": chord[:, None] <= 2.0 * radii + cfg.chord_margin_sigma * cfg.sigma_r,
            "residual": rms <= cfg.residual_rms_max_sigma * cfg.sigma_r,
            "free_radius": (free_r[:, None] >= cfg.free_radius_ratio[0] * radii)
            & (free_r[:, None] <= cfg.free_radius_ratio[1] * radii),
            "iav": np.broadcast_to(
                (
                    (iav_mean >= lo)
                    & (iav_mean <= hi)
                    & (iav_std <= np.radians(cfg.iav_std_max_deg))
                )[:, None],
                rms.shape,
            ),
            "line": lrms[:, None] >= cfg.line_ratio_min * rms,
        }
        passed = np.ones(rms.shape, dtype=bool)
        for reason in REJECT_REASONS:
            fails = passed.any(1) & ~(passed & checks[reason]).any(1)
            counts[f"rejected_{reason}"] += int(np.count_nonzero(fails))
            passed &= checks[reason]
        ok = passed.any(1)
        best = np.argmin(np.where(passed, rms, np.inf), axis=1)
        sel = np.flatnonzero(ok)
        if len(sel) == 0:
            return []
        b = best[sel]
        start_occ, end_occ = occluded_ends(seg)
        occ = start_occ[cand[sel]] | end_occ[cand[sel]]
        dets = self._build(
            seg,
            start[sel],
            length[sel],
            b,
            centres[sel, b],
            info[sel, b],
            rms[sel, b],
            occ,
            extra={
                "iav_mean": iav_mean[sel],
                "iav_std": iav_std[sel],
                "free_radius": free_r[sel],
                "line_rms": lrms[sel],
            },
        )
        return list(zip(cand[sel].tolist(), dets, strict=True))

    def _merged(self, seg: Segmentation, accepted: np.ndarray, counts: dict[str, int]):
        """Cylinders ABD merged into a wall: always NEAR_WALL (reported, never fused)."""
        cfg = self.config
        start, stop = bulge_runs(
            seg, accepted, cfg.max_radius, cfg.sigma_r, cfg.bump_min_sigma, cfg.n_min_fit
        )
        counts["bulges"] = len(start)
        if len(start) == 0:
            return []
        length = stop - start
        xs, ys, _, centres, info, rms = self._fits(seg, start, length)
        rows = np.arange(len(start))
        chord = np.hypot(xs[rows, length - 1] - xs[:, 0], ys[rows, length - 1] - ys[:, 0])
        radii = self._radii[None, :]
        good = (rms <= cfg.residual_rms_max_sigma * cfg.sigma_r) & (
            chord[:, None] <= 2.0 * radii + cfg.chord_margin_sigma * cfg.sigma_r
        )
        sel = np.flatnonzero(good.any(1))
        if len(sel) == 0:
            return []
        b = np.argmin(np.where(good, rms, np.inf), axis=1)[sel]
        return self._build(
            seg,
            start[sel],
            length[sel],
            b,
            centres[sel, b],
            info[sel, b],
            rms[sel, b],
            np.zeros(len(sel), dtype=bool),
            force_near_wall=True,
        )

    def _build(
        self,
        seg,
        start,
        length,
        cls_idx,
        centre,
        info,
        rms,
        occluded,
        *,
        extra=None,
        force_near_wall=False,
    ) -> list[Detection]:
        cfg = self.config
        det = info[:, 0, 0] * info[:, 1, 1] - info[:, 0, 1] ** 2
        inv = (
            np.stack(
                [
                    np.stack([info[:, 1, 1], -info[:, 0, 1]], -1),
                    np.stack([-info[:, 1, 0], info[:, 0, 0]], -1),
                ],
                -2,
            )
            / det[:, None, None]
        )
        cov = cfg.sigma_r**2 * inv
        if cfg.occlusion == "inflate":
            cov = np.where(occluded[:, None, None], cov * cfg.occlusion_inflation, cov)
        radius = self._radii[cls_idx]
        clear = clearance(seg, centre, radius + 3.0 * cfg.sigma_r)
        c_base, cov_base = to_base_link(centre, cov, cfg.mount)
        rho, phi, rz = range_bearing(c_base, cov_base, cfg.r_extra)
        rho = rho + cfg.range_bias_gain * cfg.sigma_r**2 / radius
        c_base = rho[:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
        t_mid = seg.t[(start + length // 2) % len(seg.t)]
        out = []
        for j in range(len(start)):
            if force_near_wall or clear[j] < cfg.near_wall_m:
                status = DetectionStatus.NEAR_WALL
            elif occluded[j]:
                status = (
                    DetectionStatus.OCCLUDED_INFLATED
                    if cfg.occlusion == "inflate"
                    else DetectionStatus.OCCLUDED
                )
            else:
                status = DetectionStatus.OK
            quality = {k: float(v[j]) for k, v in (extra or {}).items()}
            out.append(
                Detection(
                    t=float(t_mid[j]),
                    range=float(rho[j]),
                    bearing=float(phi[j]),
                    R=rz[j],
                    centre=c_base[j],
                    centre_cov=cov_base[j],
                    cls=cfg.cylinders[cls_idx[j]].name,
                    radius=float(radius[j]),
                    status=status,
                    n_points=int(length[j]),
                    rms=float(rms[j]),
                    clearance=float(clear[j]),
                    **quality,
                )
            )
        return out
