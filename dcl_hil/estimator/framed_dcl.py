"""DCL for robots that start in their own, unknown frames: the team aligns through the exchanges.

Every robot starts its agent in its own frame (its odometry frame: any heading, any origin).
One robot, `reference`, defines the team's frame. A robot observed by an agent already in the
reference frame while itself still in its own is aligned with the pairwise exchange DCL already
runs (`dcl.py`: notice → snapshot → reply), with no new message type:

- its snapshot (its belief at t in its own frame) is a fix for the observer's
  `frames.FrameBootstrap`: the observer's pose in the reference frame, robot j's pose in its own
  frame, both covariances and the measurement. No joint update is made from it (robot j's belief
  is in another frame), and the reply says "not applied", so robot j keeps its belief;
- once the bootstrap is ready — judged on j's pose *relative to* the observer
  (`frames.relative_readiness`), since the reference robot may itself only dead-reckon — the
  observer moves j's snapshot into the reference frame
  (`frames.into_reference`: pose, covariance and the cross-covariance with its own belief, which
  the transform's estimate shares), stores that cross-covariance as its factor σ_ij and sends it
  as an applied `JointReply`. Robot j takes it exactly as it takes any joint update (restore at t,
  adopt, σ_ji = I, replay its odometry since t, which is frame-free) and is in the reference frame
  from then on; its snapshots say so (flag `IN_REFERENCE`), and its later exchanges are ordinary
  joint updates. The fixes used by the bootstrap are not fused again.

A lost alignment reply leaves robot j in its own frame; its next snapshot lacks the flag, so the
observer, whose bootstrap still holds the fixes, aligns it again. Two robots both still in their
own frames cannot align each other (counted "unaligned"); a robot in its own frame observing one
in the reference frame does not align itself (counted "unaligned" too). Fixes consumed by the
bootstrap count "aligning", the one that completes it "aligned".

Private landmark updates need the map frame, which no robot knows here: only relative DCL.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from dcl_hil.estimator.dcl import DCL, Agent, Pending
from dcl_hil.estimator.ekf import is_pd
from dcl_hil.estimator.frames import (
    BootstrapConfig,
    FrameBootstrap,
    FrameEstimate,
    MutualObservation,
    into_reference,
    relative_readiness,
)
from dcl_hil.estimator.messages import BeliefSnapshot, JointReply, tri, untri

IN_REFERENCE = 0x20  # BeliefSnapshot flag: the sender's belief is in the reference frame
FRAME_OUTCOMES = ("aligning", "aligned", "unaligned")


class FramedDCL(DCL):
    """Relative-only DCL whose agents start in their own frames (see the module docstring).

    `reference` is the robot whose frame the team adopts; `bootstrap` the readiness limits and
    robot j's cylinder offset. `aligned_at` maps each hosted robot in the reference frame to the
    time its belief moved there (the arrival of the aligning reply; the reference robot: t0);
    `alignment(j)` is an observer's last bootstrap estimate for robot j.
    """

    name = "DCL"
    uses_landmarks = False

    def __init__(
        self,
        initial: Mapping[int, tuple[np.ndarray, np.ndarray]],
        t0: float,
        config=None,
        *,
        reference: int,
        bootstrap: BootstrapConfig | None = None,
        **options,
    ) -> None:
        options.pop("use_landmarks", None)
        super().__init__(initial, t0, config, use_landmarks=False, **options)
        self.reference = int(reference)
        self.bootstrap_config = bootstrap or BootstrapConfig()
        self.aligned_at: dict[int, float] = {r: self.t0 for r in self.agents if r == reference}
        self._boots: dict[tuple[int, int], FrameBootstrap] = {}
        self._estimates: dict[tuple[int, int], FrameEstimate] = {}
        counts = self.accounting.counts["robot"]
        for outcome in FRAME_OUTCOMES:
            counts.setdefault(outcome, 0)

    def fixes(self, robot: int) -> int:
        """Fixes of `robot` the bootstraps hosted here have taken."""
        return sum(len(b.observations) for (_, j), b in self._boots.items() if j == robot)

    def alignment(self, robot: int) -> FrameEstimate | None:
        """The last bootstrap estimate of `robot`'s frame made by an observer hosted here."""
        found = [e for (_, j), e in self._estimates.items() if j == robot]
        return found[-1] if found else None

    def _send(self, msg, t: float) -> None:
        if isinstance(msg, BeliefSnapshot) and msg.src in self.aligned_at:
            msg = BeliefSnapshot(
                msg.src, msg.dst, msg.seq, msg.t_ns, msg.x, msg.P, msg.sigma,
                flags=msg.flags | IN_REFERENCE,
            )  # fmt: skip
        super()._send(msg, t)

    def _joint(self, i: Agent, msg: BeliefSnapshot, p: Pending, now: float):
        if msg.flags & IN_REFERENCE and i.id in self.aligned_at:
            return super()._joint(i, msg, p, now)
        xj, Pjj = np.array(msg.x), untri(msg.P)
        if i.id not in self.aligned_at:
            self.accounting.count("robot", "unaligned")
            return False, msg.x, msg.P, None
        key = (i.id, msg.src)
        boot = self._boots.setdefault(key, FrameBootstrap(self.bootstrap_config))
        boot.add(MutualObservation(p.t, p.z, np.asarray(p.R, float), i.x.copy(), xj, i.P, Pjj))
        estimate = boot.estimate()
        why = "too few fixes to solve" if not estimate.used else "heading unobservable"
        if estimate.used and np.isfinite(estimate.cov).all():
            x2, P22, P12 = into_reference(boot.observations, estimate, xj, Pjj, boot.config)
            why = relative_readiness(estimate, i.x, i.P, x2, P22, P12, boot.config)
            if not why and not is_pd(np.block([[i.P, P12], [P12.T, P22]])):
                why = "joint covariance not positive definite"  # linearization broke down
        self._estimates[key] = replace(estimate, ready=not why, reason=why or "ok")
        if why:
            self.accounting.count("robot", "aligning")
            return False, msg.x, msg.P, None
        i.sigma[msg.src] = P12
        i.invalid.discard(msg.src)
        self.accounting.count("robot", "aligned")
        self.comm["exchanges"] += 1
        i.exchanges += 1
        return True, tuple(x2.tolist()), tri(P22), None

    def _on_reply(self, j: Agent, msg: JointReply, now: float) -> None:
        aligning = j.id not in self.aligned_at and j.pending is not None
        exchanges = j.exchanges
        super()._on_reply(j, msg, now)
        if aligning and j.exchanges > exchanges:  # an applied reply to a robot in its own frame
            self.aligned_at[j.id] = now
