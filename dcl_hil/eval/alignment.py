"""Scoring the unknown-frames runs: time to alignment, errors after it, and trials never aligned.

How errors are made comparable. The estimates of an aligned team are in the reference robot's
own frame, which nobody knows in the map; to score them, they are moved into the map with that
one frame (`FramedRun.frames[reference]`, the truth of the anchor's frame, used by the scoring
only: pose x ↦ F ∘ x, covariance rotated alike). A robot's estimates before its alignment are in
its own frame and are not scored. The epochs scored in a trial are those at which every robot
of the team is in the reference frame ("after alignment"); the known-frames method is scored over
exactly the same epochs of the same trials, so the two rows compare like with like. RMSE and
NEES pool those epochs over trials (as Table I does), per robot and team.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dcl_hil.eval.metrics import method_metrics


def to_map(frame: np.ndarray, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses (K×3) and covariances (K×3×3) in `frame` (a pose in the map) moved into the map."""
    c, s = np.cos(frame[2]), np.sin(frame[2])
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = x @ R.T
    out[:, :2] += frame[:2]
    out[:, 2] = (out[:, 2] + frame[2] + np.pi) % (2 * np.pi) - np.pi
    return out, R @ P @ R.T


def _team_aligned(run) -> np.ndarray:
    return np.logical_and.reduce([run.in_reference[r] for r in sorted(run.in_reference)])


def _pooled(results, pick, masks) -> dict | None:
    """method_metrics over the masked epochs of all trials (None when no epoch is left)."""
    if not any(m.any() for m in masks):
        return None
    estimates, truth = {}, {}
    for r in sorted(pick(results[0])):
        xs, Ps, poses = [], [], []
        for res, mask in zip(results, masks, strict=True):
            x, P = pick(res)[r]
            xs.append(x[mask])
            Ps.append(P[mask])
            poses.append(res.truth()[r][mask])
        pose = np.concatenate(poses)
        estimates[r] = (np.concatenate(xs), np.concatenate(Ps))
        truth[r] = (pose, np.ones(len(pose), bool))
    return method_metrics(estimates, truth)


def _in_map(run) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    frame = run.frames[run.reference]
    return {r: to_map(frame, x, P) for r, (x, P) in run.estimates.items()}


def _team(metrics: Mapping[str, Any] | None, key: str) -> float | None:
    return None if metrics is None else float(metrics["team"][key])


def frames_section(results: Sequence, names: Sequence[str]) -> dict:
    """metrics["unknown_frames"]: per method, pooled figures after alignment beside the known
    method's over the same epochs, and per trial the alignment time or why it never came."""
    out: dict = {"scoring": __doc__.split("\n\n")[1].replace("\n", " ")}
    for name in names:

        def framed(res, m=name):
            return _in_map(res.frames[m])

        def known(res, m=name):
            return res.runs[m].estimates

        masks, trials, never = [], [], []
        for res in results:
            run = res.frames[name]
            mask = _team_aligned(run)
            masks.append(mask)
            times = [t for r, t in run.aligned_at.items() if r != run.reference]
            aligned = all(t is not None for t in times)
            entry = {
                "trial": res.record.trial,
                "reference": run.reference,
                "time_to_alignment_s": max(times, default=0.0) if aligned else None,
                "epochs_after_alignment": int(mask.sum()),
                "fixes": run.fixes,
                "accounting": run.accounting.get("robot", {}),
            }
            if run.why:
                entry["never_aligned"] = {f"robot{r}": why for r, why in run.why.items()}
                never.extend(
                    {"trial": res.record.trial, "robot": r, "why": why}
                    for r, why in run.why.items()
                )
            if mask.any():
                ours, theirs = _pooled([res], framed, [mask]), _pooled([res], known, [mask])
                entry.update(
                    rmse_pos=_team(ours, "rmse_pos"),
                    mean_nees=_team(ours, "mean_nees"),
                    known_rmse_pos=_team(theirs, "rmse_pos"),
                    known_mean_nees=_team(theirs, "mean_nees"),
                )
            trials.append(entry)
        times = [t["time_to_alignment_s"] for t in trials if t["time_to_alignment_s"] is not None]
        out[name] = {
            "trials": len(trials),
            "aligned_trials": len(times),
            "time_to_alignment_s": {
                "mean": float(np.mean(times)) if times else None,
                "median": float(np.median(times)) if times else None,
                "max": float(np.max(times)) if times else None,
            },
            "never_aligned": never,
            "after_alignment": _pooled(results, framed, masks),
            "known_same_epochs": _pooled(results, known, masks),
            "per_trial": trials,
        }
    return out
