"""Association of detections to robot 2 or a static landmark by Mahalanobis gating (§6.5).

The caller supplies each target's predicted measurement ẑ and its predicted covariance H P Hᵀ
(without R). For robot 2 that must be the joint term with the cross-covariances (reference §1.3:
H1P11H1ᵀ + H1P12H2ᵀ + H2P21H1ᵀ + H2P22H2ᵀ); a gate computed without them changes decisions
between CCL and DCL. S = H P Hᵀ + R_detection, d² = νᵀS⁻¹ν with the bearing wrapped.
A detection passing the gate of two targets is ambiguous and skipped; each target is used at
most once per scan (the smallest d² keeps it, the others are counted as duplicates).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dcl_hil.estimator.frontend.detection import Detection
from dcl_hil.estimator.models import wrap_array

CHI2_2DOF_95 = 5.991464547107979


@dataclass(frozen=True, slots=True)
class Target:
    """A predicted target: `z` = (range, bearing) in robot 1's base_link, `S_pred` = H P Hᵀ.

    `cls` restricts the target to detections of that cylinder class (None accepts any).
    """

    id: str
    z: np.ndarray
    S_pred: np.ndarray
    cls: str | None = None

    @staticmethod
    def from_position(
        target_id: str, position: np.ndarray, cov: np.ndarray, cls: str | None = None
    ) -> Target:
        """From a predicted position (2,) in robot 1's base_link and its 2×2 covariance."""
        x, y = float(position[0]), float(position[1])
        q = x * x + y * y
        rho = np.sqrt(q)
        j = np.array([[x / rho, y / rho], [-y / q, x / q]])
        return Target(target_id, np.array([rho, np.arctan2(y, x)]), j @ cov @ j.T, cls)


@dataclass(frozen=True, slots=True)
class Association:
    """Detections with `target`/`d2` filled where associated, and the accounting."""

    detections: tuple[Detection, ...]
    counts: dict[str, int]

    @property
    def associated(self) -> tuple[Detection, ...]:
        return tuple(d for d in self.detections if d.target is not None)


def mahalanobis2(detections: list[Detection], targets: list[Target]) -> np.ndarray:
    """d² matrix (detections × targets); inf where the cylinder class does not match."""
    if not detections or not targets:
        return np.full((len(detections), len(targets)), np.inf)
    z = np.array([d.z for d in detections])[:, None, :]
    r = np.array([d.R for d in detections])[:, None]
    zt = np.array([t.z for t in targets])[None]
    s = r + np.array([t.S_pred for t in targets])[None]
    nu = z - zt
    nu[..., 1] = wrap_array(nu[..., 1])
    d2 = np.einsum("...i,...i->...", nu, np.linalg.solve(s, nu[..., None])[..., 0])
    ok = np.array([[t.cls is None or t.cls == d.cls for t in targets] for d in detections])
    return np.where(ok, d2, np.inf)


def associate(
    detections: tuple[Detection, ...] | list[Detection],
    targets: list[Target],
    gate: float = CHI2_2DOF_95,
) -> Association:
    """Gate every fusable detection against every target; see the module docstring."""
    dets = list(detections)
    fusable = [i for i, d in enumerate(dets) if d.fusable]
    counts = {
        "not_fusable": len(dets) - len(fusable),
        "associated": 0,
        "gated_out": 0,
        "ambiguous": 0,
        "duplicate": 0,
    }
    d2 = mahalanobis2([dets[i] for i in fusable], targets)
    passing = d2 <= gate
    claims: dict[int, list[tuple[float, int]]] = {}
    for row, i in enumerate(fusable):
        hits = np.flatnonzero(passing[row])
        if len(hits) == 0:
            counts["gated_out"] += 1
        elif len(hits) > 1:
            counts["ambiguous"] += 1
        else:
            claims.setdefault(int(hits[0]), []).append((float(d2[row, hits[0]]), i))
    for k, claim in claims.items():
        claim.sort()
        best_d2, i = claim[0]
        dets[i] = replace(dets[i], target=targets[k].id, d2=best_d2)
        counts["associated"] += 1
        counts["duplicate"] += len(claim) - 1
    return Association(tuple(dets), counts)
