"""DCL and DCL-LM: per-robot agents after Luft, Schubert, Roumeliotis, Burgard (IJRR 2018).

Each `Agent` holds only its own pose x_i, covariance Σ_ii, input clock, and one 3×3 factor σ_ij
per robot it has become correlated with (absent = 0); Σ_ij = σ_ij σ_jiᵀ is rebuilt only inside an
exchange. Memory per robot: 12 + 9(N−1) floats. Algorithms (estimation.md §2):

- prediction (local, exact): x_i ← f(x_i, u), Σ_ii ← FΣ_iiFᵀ + GQGᵀ, σ_ij ← F σ_ij for all j;
- private landmark update (local, DCL-LM): EKF on (x_i, Σ_ii), Λ_i = Σ_ii⁺(Σ_ii⁻)⁻¹,
  σ_ij ← Λ_i σ_ij for all j (the paper's §II-E omits this; it is required);
- joint update when i measures j at t (pairwise, three messages, `messages.py`):
    1. i predicts to t and sends ObservationNotice(t) to j;
    2. j predicts to t, keeps its prior, replies BeliefSnapshot(x_j, Σ_jj, σ_ji);
    3. i rebuilds Σ_ij, checks the 6×6 prior is positive definite, gates with the full joint S,
       runs the joint Joseph update, scales its third-party factors σ_ik ← Λ_i σ_ik with its prior
       Σ_ii, stores σ_ij ← Σ_ij⁺, writes its belief and sends JointReply(x_j⁺, Σ_jj⁺);
    4. j scales σ_jk ← Λ_j σ_jk (k ∉ {i, j}) with its kept prior, sets σ_ji ← I, writes its belief.
  That is `third_party="luft"`. The default, "exact", replaces the Λ-scalings of steps 3–4 by
  the centralized (Schmidt) rows: j's snapshot also carries its factors σ_jk (FactorSnapshot),
  i broadcasts one ThirdPartyUpdate with T = I − KH and every third party's σ_ik, σ_jk, each
  third party k updates its two factors, and i and j hold σ_ik = σ_jk = I (docs/estimator.md,
  "DCL with three or more robots"). Per-pair versions catch a lost or overtaken row: that pair
  falls back to CI (counted as gaps, conflicts, tainted in `comm_stats`). Two robots have no
  third parties: the three messages and their bytes are Luft's.

Time and the link. Messages go through `link.send` and come back from `link.deliver(now)`, which
the team calls after every event (repeatedly, so a zero-latency link finishes the exchange at t).
While an exchange is open, both agents keep a checkpoint of their state at t and log the local
events (odometry, private updates) they apply after t; when the answer arrives they restore the
checkpoint, apply the joint step at t and replay the log, which gives the result an instant
exchange would have given. An agent with an open exchange refuses new ones (counted "busy"), and
`estimate()` returns the live belief, which does not include an exchange still open. Call
`flush(now)` at the end of the data to let open exchanges complete or time out.

What happens when a message is lost or late (`reply_timeout`, default 1 s after t):
- notice or snapshot lost / late: the observer gives up at the timeout, its belief is unchanged
  and the measurement counts as "lost"; a snapshot that arrives after that is ignored;
- latency: the observed robot keeps a short history (`history_s`, default = `reply_timeout`) of
  its local events with the state before each, so it can answer about a time it has already
  passed: it rebuilds its belief at t, answers, and replays. If t is older than that history (or
  than its last completed exchange, after which the history is cleared) it answers "stale" and
  the observer drops the measurement ("late");
- reply lost / late: the observer has already applied the update (σ_ij = Σ_ij⁺) but j has not, so
  the factor pair is wrong. At the timeout j marks the pair invalid and keeps its own belief; a
  reply arriving after that is ignored. The next exchange of this pair (either direction) sees
  the invalid flag and fuses with covariance intersection (`ci_joint_prior`): the joint prior
  blkdiag(Σ_ii/ω, Σ_jj/(1−ω)) bounds every cross-covariance, ω minimizes trace Σ_ii⁺. That
  exchange re-establishes the factors. Counted as "ci" in `comm_stats`.

One process per robot (the node). An instance hosts the agents of `local` (default: every robot
in `initial`) and reaches every other robot only through `link`; handlers touch the addressed
local agent only, so the same code runs as one team or split across processes:

    node1 = DCL(initial={1: (x1, P1)}, t0=t0, config=cfg, link=endpoint1, local={1})
    node2 = DCL(initial={2: (x2, P2)}, t0=t0, config=cfg, link=endpoint2, local={2})
    node1.process(RobotObservation(observer=1, observed=2, ...))   # node 1 knows only the id 2
    settle([node1, node2], t, hub.next_arrival)                     # lockstep, one process

In real time each node calls `poll(now)` from its loop; in lockstep `settle` polls every node at
each arrival time up to `now` (polling one node far ahead of its partner would time out exchanges
whose answer the partner has not been polled to send yet). Each node gets only its own robots'
events (others count "unknown") and `estimate(r)` only for r in `local`. `peers` restricts which
remote ids may be observed (default: with `local`, any id a message can address and not hosted;
without it, none: the instance is the whole team, and any other id counts "unknown"). The link
must hand each instance only messages for its robots (a `ZenohLink(local=…)`, or a
`dcl_hil.link.LinkHub` endpoint in one process); a message for another robot raises. With the
same events and a deterministic link the split team gives the single-instance team's result
(tests/test_estimator_nodes.py).
`cross0={(a, b): Σ_ab}` sets σ_ab at a and σ_ba = I at b, each where hosted.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dgesv

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.ekf import (
    ekf_update,
    identity,
    is_pd,
    passes_gate,
    pose_ok,
    sym2_inverse,
    symmetrize,
)
from dcl_hil.estimator.errors import EstimatorError, MessageFormatError
from dcl_hil.estimator.events import (
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.link import DirectLink
from dcl_hil.estimator.messages import (
    APPLIED,
    BROADCAST,
    FACTOR_VALID,
    ID_ROW,
    NODE_IDS,
    NOTIFIED,
    ROW_INVALID,
    SNAPSHOT_ROW,
    UPDATE_ROW,
    BeliefSnapshot,
    FactorReply,
    FactorSnapshot,
    JointReply,
    ObservationNotice,
    ThirdPartyUpdate,
    decode,
    from_ns,
    is_node_id,
    to_ns,
    tri,
    untri,
)
from dcl_hil.estimator.models import (
    innovation,
    landmark_model,
    predict,
    wrap,
)
from dcl_hil.estimator.team import TIME_EPS, InputClock, TeamMethod
from dcl_hil.estimator.validate import pollable

# The 2-D products go through np.dot: the same BLAS call as `@` (gemm, gemv: bit for bit,
# tested) with less dispatch around it, which at 6×6 is most of the cost.
dot = np.dot
STALE = 0x04  # BeliefSnapshot flag: the observed robot has moved past t and cannot answer
BUSY = 0x08  # BeliefSnapshot flag: the observed robot has another exchange open
REFUSED = 0x10  # BeliefSnapshot flag: its belief predicted to t would not be healthy
THIRD_PARTY = ("exact", "luft", "none")
EYE3 = np.eye(3)
EYE3.flags.writeable = False  # DCL(third_party=…), estimation.md §2.1 step 4
ZERO3 = np.zeros((3, 3))
ZERO3.flags.writeable = False  # σ_ij of a robot never met


@dataclass
class Pending:
    """An open exchange: the agent's checkpoint at t and the local events applied since (the
    checkpoint is taken before the first of them: None while there are none, the live belief
    is then the one at t)."""

    role: str  # "observer" | "observed"
    partner: int
    seq: int
    t: float
    checkpoint: dict | None
    z: np.ndarray | None = None
    R: np.ndarray | None = None
    log: list = field(default_factory=list)


class Factors:
    """An agent's cross-covariance factors σ_ij, stacked (M×3×3) so that the prediction and the
    Λ-scalings are one batched matmul whatever the team size. `arr` holds the ids in slot order
    and `ver` each pair's version: the third-party updates of the pair since its last exchange
    (exact mode), which both ends count and compare to detect a lost or reordered update.
    `_slot[id]` is each id's slot (−1: none), a table as long as the largest id + 1 (ids are
    u16 on the link), so a whole row set is located in one gather. `ids`, `arr` and `_slot`
    are replaced, never written, when ids are added: copies share them."""

    def __init__(self) -> None:
        self.ids: dict[int, int] = {}
        self.stack = np.zeros((0, 3, 3))
        self.arr = np.zeros(0, dtype=np.int64)
        self.ver = np.zeros(0, dtype=np.int64)
        self._slot = np.zeros(0, dtype=np.int64)

    def get(self, j: int, default=None):
        k = self.ids.get(j)
        return default if k is None else self.stack[k]

    def version(self, j: int) -> int:
        k = self.ids.get(j)
        return 0 if k is None else int(self.ver[k])

    def set_version(self, j: int, v: int) -> None:
        self.ver[self.ids[j]] = v

    def __contains__(self, j: int) -> bool:
        return j in self.ids

    def __setitem__(self, j: int, value: np.ndarray) -> None:
        k = self.ids.get(j)
        if k is None:
            k = self.ensure(np.array([j]))[0]
        self.stack[k] = value

    def positions(self, ids: np.ndarray) -> np.ndarray:
        """The slot of each id, −1 where absent (vectorized: no per-id Python). `ids` is
        taken as a contiguous int64 copy first: a field of packed message rows is an
        unaligned strided view, on which every ufunc and the gather take numpy's slow path."""
        table = self._slot
        ids = np.array(ids, dtype=np.int64)
        if not len(ids) or ids.max() < len(table):
            return table[ids]
        inside = ids < len(table)
        pos = np.full(len(ids), -1, dtype=np.int64)
        pos[inside] = table[ids[inside]]
        return pos

    def ensure(self, ids: np.ndarray) -> np.ndarray:
        """The slots of `ids`, adding the missing ones (factor 0, version 0)."""
        pos = self.positions(ids)
        if len(pos) and pos.min() < 0:
            new = pos < 0
            start, added = len(self.arr), np.asarray(ids, dtype=np.int64)[new]
            self.arr = np.concatenate([self.arr, added])
            self.stack = np.concatenate([self.stack, np.zeros((len(added), 3, 3))])
            self.ver = np.concatenate([self.ver, np.zeros(len(added), dtype=np.int64)])
            slots = range(start, len(self.arr))
            self.ids = {**self.ids, **dict(zip(added.tolist(), slots, strict=True))}
            pos[new] = np.arange(start, len(self.arr))
            grow = max(int(added.max()) + 1 - len(self._slot), 0)
            self._slot = np.concatenate([self._slot, np.full(grow, -1, dtype=np.int64)])
            self._slot[added] = pos[new]
        return pos

    def left_multiply(self, M: np.ndarray, exclude: tuple[int, ...] = ()) -> None:
        """σ_ij ← M σ_ij for every j not in `exclude`.

        One 3×3M product, M [σ_i1 … σ_iM], instead of M batched 3×3 ones: one BLAS call
        rather than one per factor, the same dot products (bit for bit, tested). The result
        is kept as the (M, 3, 3) view of that 3×3M product, so the next one needs no copy."""
        n = len(self.arr)
        if not n:
            return
        keep = [self.ids[j] for j in exclude if j in self.ids]
        saved = self.stack[keep].copy() if keep else None
        wide = self.stack.transpose(1, 0, 2).reshape(3, 3 * n)
        self.stack = dot(M, wide).reshape(3, n, 3).transpose(1, 0, 2)
        if keep:
            self.stack[keep] = saved

    def copy(self) -> Factors:
        out = Factors.__new__(Factors)
        out.ids, out.arr, out._slot = self.ids, self.arr, self._slot  # replaced, not written
        out.stack, out.ver = self.stack.copy(), self.ver.copy()
        return out


class Agent:
    """One robot's share of the DCL filter (no access to other agents' state)."""

    def __init__(self, robot: int, x0: np.ndarray, P0: np.ndarray, t0: float, config) -> None:
        self.id = robot
        self.config = config
        self.x = x0.copy()
        self.P = P0.copy()
        self.clock = InputClock(t0)
        self.sigma = Factors()
        self.invalid: set[int] = set()
        self.pending: Pending | None = None
        # (t, kind, event, landmark, state before the event): lets the agent answer a notice
        # about a time it has already passed (link latency). Cleared when an exchange completes.
        self.history: list[tuple] = []
        self.exchanges = 0  # completed exchanges this robot took part in, observer or observed
        self.last_joint_t = -np.inf  # time of its newest joint update (exact mode: conflicts)

    # -- state snapshot for replay ---------------------------------------------------------------
    def checkpoint(self) -> dict:
        return {
            "x": self.x.copy(),
            "P": self.P.copy(),
            "clock": self.clock.copy(),
            "sigma": self.sigma.copy(),
        }

    def restore(self, cp: dict) -> None:
        self.x, self.P = cp["x"].copy(), cp["P"].copy()
        self.clock = cp["clock"].copy()
        self.sigma = cp["sigma"].copy()

    # -- Algorithm 1: prediction -----------------------------------------------------------------
    def propagate(self, dt: float, v: float, w: float) -> bool:
        """Predict by dt; False (nothing changed) if the belief would not be healthy."""
        cfg, sigma = self.config, self.sigma
        x, P, F = predict(
            self.x, self.P, v, w, dt, cfg.midpoint, cfg.noise, jacobian=bool(sigma.ids)
        )
        if not pose_ok(x, P):
            return False
        self.x, self.P = x, P
        if F is not None:
            sigma.left_multiply(F)
        return True

    def predict_to(self, t: float) -> bool:
        dt = t - self.clock.t
        if dt > 0.0:
            if not self.propagate(dt, self.clock.v, self.clock.w):
                return False
            self.clock.t = t
        return True

    def scale_factors(self, P_prior: np.ndarray, exclude: tuple[int, ...] = ()) -> None:
        """σ_ik ← Λ σ_ik with Λ = Σ_ii⁺ (Σ_ii⁻)⁻¹ = ((Σ_ii⁻)⁻¹ Σ_ii⁺)ᵀ (linear solve; Σ symmetric).

        LAPACK's gesv directly: the same LU solve as `np.linalg.solve` (bit for bit) without
        its ~3 µs of per-call checks, which dominate at 3×3.
        """
        if any(k not in exclude for k in self.sigma.ids):
            _, _, X, info = dgesv(P_prior, self.P)
            if info != 0:
                raise np.linalg.LinAlgError(f"singular prior covariance of robot {self.id}")
            self.sigma.left_multiply(X.T, exclude)

    # -- Algorithm 2: private update -------------------------------------------------------------
    def private_update(
        self, H: np.ndarray, r: np.ndarray, R: np.ndarray, gate: float | None
    ) -> tuple[str, float]:
        """Landmark EKF update of (x_i, Σ_ii), then σ_ij ← Λ_i σ_ij; returns (outcome, NIS),
        outcome "fused", "gated" or "covariance" (the posterior was not healthy: not taken)."""
        x, P, d2 = ekf_update(self.x, self.P, H, r, R, gate)
        if x is None:
            return "gated", d2
        x[2] = wrap(x[2])
        if not pose_ok(x, P):
            return "covariance", d2
        P_prior = self.P
        self.x, self.P = x, P
        self.scale_factors(P_prior)
        return "fused", d2


def ci_weight(Pii, Pjj, H1, H2, R) -> float:
    """CI weight ω minimizing the trace of the joint posterior under blkdiag(Σ_ii/ω, Σ_jj/(1−ω)).

    Both robots take the update, so both posteriors count: minimizing Σ_ii⁺ alone drives ω → 1,
    inflates Σ_jj without bound and lets any outlier through the gate onto robot j.
    """
    from scipy.optimize import minimize_scalar  # here: its import is ≈ 0.5 s of every start-up

    H = np.hstack([H1, H2])

    def cost(w: float) -> float:
        prior = np.zeros((6, 6))
        prior[:3, :3], prior[3:, 3:] = Pii / w, Pjj / (1.0 - w)
        PHt = prior @ H.T
        S = H @ PHt + R
        return float(np.trace(prior) - np.trace(PHt @ np.linalg.solve(S, PHt.T)))

    return float(minimize_scalar(cost, bounds=(0.05, 0.95), method="bounded").x)


class DCL(TeamMethod):
    """Decentralized CL over a link; relative measurements only (DCL-LM adds landmarks)."""

    name = "DCL"
    uses_robots = True
    uses_link = True

    def __init__(
        self,
        initial: Mapping[int, tuple[np.ndarray, np.ndarray]],
        t0: float,
        config: FilterConfig | None = None,
        *,
        use_landmarks: bool | None = None,
        link=None,
        reply_timeout: float = 1.0,
        third_party: str = "exact",
        history_s: float | None = None,
        cross0: Mapping[tuple[int, int], np.ndarray] | None = None,
        local: Iterable[int] | None = None,
        peers: Iterable[int] | None = None,
    ) -> None:
        super().__init__(initial, t0, config, use_landmarks=use_landmarks)
        hosted = set(self.initial) if local is None else {int(r) for r in local}
        missing = sorted(hosted - set(self.initial))
        if not hosted or missing:
            raise ConfigError("local", f"robots {missing or '{}'} need an initial belief")
        if not all(map(is_node_id, hosted)):
            raise ConfigError("local", f"robot ids {sorted(hosted)} must lie in 0..{NODE_IDS[-1]}")
        if peers is not None:
            self.peers = frozenset(int(r) for r in peers) - hosted
        else:  # the whole team in one instance has no remote robots; a node may reach any
            self.peers = frozenset() if local is None else None
        self.agents = {r: Agent(r, *self.initial[r], self.t0, self.config) for r in sorted(hosted)}
        self.robots = sorted(self.agents)
        self._robot_ids = np.array(self.robots, dtype=np.int64)
        for (a, b), Pab in (cross0 or {}).items():  # Σ_ab = σ_ab σ_baᵀ with σ_ba = I
            if a in self.agents:
                self.agents[a].sigma[b] = np.array(Pab, dtype=float)
            if b in self.agents:
                self.agents[b].sigma[a] = np.eye(3)
        self.link = link if link is not None else DirectLink()
        self.reply_timeout = reply_timeout
        # history is only needed when answers can be late; the default (perfect) link needs none
        if history_s is None:
            history_s = 0.0 if link is None else reply_timeout
        self.history_s = history_s
        if third_party not in THIRD_PARTY:
            raise ConfigError("third_party", f"{third_party!r}; choose from {list(THIRD_PARTY)}")
        self.third_party = third_party
        self._seq = 0
        self._now = self.t0  # the newest event time the link was polled at
        self._open: list[Agent] = []  # agents that may have an exchange open
        self.comm: dict[str, float] = {
            "messages": 0, "bytes": 0, "exchanges": 0, "ci": 0, "busy": 0,
            "timeouts": 0, "ignored": 0, "conflicts": 0, "gaps": 0, "tainted": 0,
        }  # fmt: skip
        self.bytes_by_type: dict[str, int] = {}
        self._broadcast: tuple[bytes | None, object] = (None, None)  # the last one sent
        self._handlers = {
            ObservationNotice: self._on_notice,
            BeliefSnapshot: self._on_snapshot,
            FactorSnapshot: self._on_snapshot,
            JointReply: self._on_reply,
            FactorReply: self._on_reply,
        }

    def _hosts(self, robot: int) -> bool:
        return robot in self.agents

    def _knows(self, robot: int) -> bool:
        if robot in self.agents:
            return True
        return is_node_id(robot) and (self.peers is None or robot in self.peers)

    def _belief(self, robot: int):
        a = self.agents.get(robot)
        if a is None:
            raise EstimatorError(f"robot {robot} is not hosted here (local: {self.robots})")
        return a.x, a.P, a.clock

    def _clock(self, robot: int) -> InputClock:
        return self.agents[robot].clock

    def comm_stats(self) -> dict[str, float]:
        return {**self.comm, **{f"bytes_{k}": v for k, v in self.bytes_by_type.items()}}

    # -- local events ----------------------------------------------------------------------------
    def process(self, event) -> None:
        super().process(event)
        if pollable(event.t, self._now):
            self._now = max(self._now, event.t)
            self.poll(event.t)

    def poll(self, now: float) -> int:
        """Handle every message that has arrived by `now` (answers to answers included), each
        after the timeouts due by its arrival time, then the timeouts due by `now`; returns how
        many were handled. Per-node use: call it on every node until a whole round handles
        none, so a zero-latency exchange completes at `now`. Polling late changes nothing."""
        handled = self._pump(now)
        self._expire(now)
        return handled

    def _before(self, agent: Agent) -> dict | None:
        """The agent's checkpoint before a local event, if its history or its open exchange
        (the first event logged since t) needs one."""
        p = agent.pending
        if self.history_s > 0.0 or (p is not None and p.checkpoint is None):
            return agent.checkpoint()
        return None

    def _record(self, agent: Agent, kind: str, ev, landmark, before: dict | None) -> None:
        """Log a local event for replays; `before`: the agent's checkpoint before it."""
        p = agent.pending
        if p is not None:
            if p.checkpoint is None:
                p.checkpoint = before
            p.log.append((kind, ev, landmark))
        if self.history_s > 0.0:
            h = agent.history
            h.append((ev.t, kind, ev, landmark, before))
            while h and h[0][0] < ev.t - self.history_s:
                h.pop(0)

    def _odometry(self, ev: OdometryInput) -> bool:
        agent = self.agents[ev.robot]
        before = self._before(agent)
        if not self._advance(agent.clock, ev, agent.propagate):
            return False  # not applied, so not logged for a replay either
        self._record(agent, "odometry", ev, None, before)
        return True

    def _landmark(self, ev: LandmarkObservation, landmark: np.ndarray) -> None:
        agent = self.agents[ev.robot]
        self._record(agent, "landmark", ev, landmark, self._before(agent))
        self._private(agent, ev, landmark, count=True)

    def _private(self, agent: Agent, ev, landmark, count: bool) -> None:
        """The private update; `count=False` when replaying an event counted before."""
        acc = self.accounting
        if not agent.predict_to(ev.t):
            if count:
                acc.reject("landmark", "covariance")
            return
        model = landmark_model(agent.x, landmark)
        if model is None:
            if count:
                acc.reject("landmark", "geometry")
            return
        z_hat, H = model
        r = innovation(np.array([ev.range, ev.bearing]), z_hat)
        outcome, d2 = agent.private_update(H, r, np.asarray(ev.R, dtype=float), self.config.gate)
        if count:
            acc.nis["landmark"].append(d2)
            if outcome == "covariance":
                acc.reject("landmark", outcome)
            else:
                acc.count("landmark", outcome)

    def _replay(self, agent: Agent, log: list) -> None:
        """Re-apply logged local events (a step refused now is skipped: it was counted once)."""
        for kind, ev, landmark in log:
            if kind == "odometry":
                self._advance(agent.clock, ev, agent.propagate)
            elif kind == "factors":
                self._apply_row(agent, ev, live=False)
            else:
                self._private(agent, ev, landmark, count=False)

    # -- the exchange ----------------------------------------------------------------------------
    def _send(self, msg, t: float) -> None:
        payload = msg.to_bytes()
        self.comm["messages"] += 1
        self.comm["bytes"] += len(payload)
        name = type(msg).__name__
        self.bytes_by_type[name] = self.bytes_by_type.get(name, 0) + len(payload)
        if msg.dst == BROADCAST:  # its copy comes back to this node too
            self._broadcast = (payload, msg)
        self.link.send(msg.src, msg.dst, payload, t)

    def _pump(self, now: float) -> int:
        handled = 0
        while True:
            batch = self.link.deliver(now)
            if not batch:
                return handled
            for t_arrival, _, dst, payload in batch:
                if dst not in self.agents and dst != BROADCAST:
                    raise EstimatorError(
                        f"link delivered a message for robot {dst} to the DCL hosting "
                        f"{self.robots}: give each node its own endpoint (dcl_hil.link.LinkHub)"
                    )
                handled += 1
                self._expire(t_arrival)
                if payload is self._broadcast[0]:  # the very bytes this node sent: no decoding
                    msg = self._broadcast[1]
                else:
                    try:
                        msg = decode(payload)
                    except MessageFormatError:
                        self.comm["ignored"] += 1
                        continue
                if dst == BROADCAST:
                    if isinstance(msg, ThirdPartyUpdate):
                        self._on_third_party(msg, t_arrival)
                    else:
                        self.comm["ignored"] += 1
                    continue
                handler = self._handlers.get(type(msg))
                if handler is None:  # e.g. a ThirdPartyUpdate addressed to one robot
                    self.comm["ignored"] += 1
                    continue
                handler(self.agents[dst], msg, t_arrival)  # answered on arrival

    def flush(self, now: float) -> None:
        """End of data: `poll(now)` (kept for callers of the single-process team)."""
        self.poll(now)

    def _expire(self, now: float) -> None:
        if not self._open:
            return
        self._open = list({id(a): a for a in self._open if a.pending is not None}.values())
        for agent in self._open:
            p = agent.pending
            if now - p.t <= self.reply_timeout:
                continue
            self.comm["timeouts"] += 1
            if p.role == "observer":
                self.accounting.count("robot", "lost")
            else:
                agent.invalid.add(p.partner)
            agent.pending = None

    def _relative(self, ev: RobotObservation) -> None:
        i = self.agents[ev.observer]
        if i.pending is not None:
            self.comm["busy"] += 1
            self.accounting.count("robot", "busy")
            return
        t_ns = to_ns(ev.t)
        t = from_ns(t_ns)  # the time both agents agree on, as carried by the messages
        if not i.predict_to(t):
            self.accounting.reject("robot", "covariance")
            return
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        z = np.array([ev.range, ev.bearing])
        i.pending = Pending("observer", ev.observed, self._seq, t, None, z, ev.R)
        self._open.append(i)
        self._send(ObservationNotice(i.id, ev.observed, self._seq, t_ns), ev.t)

    def _on_notice(self, j: Agent, msg: ObservationNotice, now: float) -> None:
        t = msg.t
        flags = FACTOR_VALID if msg.src not in j.invalid else 0
        if j.pending is not None:
            flags |= BUSY
        else:
            later = [h for h in j.history if h[0] > t + TIME_EPS]
            base = later[0][4] if later else None  # None: the live belief is the one at t
            if t < (j.clock if base is None else base["clock"]).t - TIME_EPS:
                flags |= STALE  # t lies before what the history covers
            else:
                log = [(kind, ev, lm) for _, kind, ev, lm, _ in later]
                if base is not None:
                    j.restore(base)
                if j.predict_to(t):
                    cp = j.checkpoint() if log else None  # the replay below moves past t
                    j.pending = Pending("observed", msg.src, msg.seq, t, cp)
                    self._open.append(j)
                    x, P = j.x.copy(), j.P.copy()
                    sigma = j.sigma.get(msg.src, np.zeros((3, 3))).copy()
                    version, rows = self._snapshot_rows(j, msg.src)
                    j.pending.log = log
                else:
                    flags |= REFUSED  # its belief at t would not be healthy
                self._replay(j, log)
        cls = BeliefSnapshot
        if not flags & (BUSY | STALE | REFUSED):
            values = {"x": tuple(x.tolist()), "P": tri(P), "sigma": tuple(sigma.ravel().tolist())}
            if version or len(rows):  # exact mode with third parties (never with two robots)
                cls, values = FactorSnapshot, {**values, "version": version, "rows": rows}
        else:
            values = {}
        self._send(cls(j.id, msg.src, msg.seq, msg.t_ns, flags=flags, **values), now)

    def _on_snapshot(self, i: Agent, msg: BeliefSnapshot, now: float) -> None:
        p = i.pending
        if p is None or p.role != "observer" or p.seq != msg.seq or p.partner != msg.src:
            self.comm["ignored"] += 1
            return
        i.pending = None
        if msg.flags & REFUSED:
            self.accounting.reject("robot", "covariance")
            return
        if msg.flags & (BUSY | STALE):
            self.accounting.count("robot", "busy" if msg.flags & BUSY else "late")
            return
        live_log = p.log
        if live_log:  # otherwise the live belief is still the checkpoint's
            i.restore(p.checkpoint)
        applied, xj, Pjj, new_ids = self._joint(i, msg, p, now)
        self._replay(i, live_log)
        i.history.clear()
        values = {"x": xj, "P": Pjj, "flags": APPLIED if applied else 0}
        if new_ids is None:
            reply = JointReply(i.id, msg.src, msg.seq, msg.t_ns, **values)
        else:  # third parties notified: j resets its factors and takes i's partners it lacked
            values["flags"] |= NOTIFIED
            rows = np.asarray(new_ids, dtype="<u2").view(ID_ROW)
            reply = FactorReply(i.id, msg.src, msg.seq, msg.t_ns, **values, rows=rows)
        self._send(reply, now)

    def _joint(self, i: Agent, msg: BeliefSnapshot, p: Pending, now: float):
        """Steps 3–5 at the observer; returns (applied, x_j⁺, Σ_jj⁺'s upper triangle, new_ids)
        as the reply carries them (msg's own values when not applied): new_ids is None unless
        third parties were notified (exact mode), then the ids of i's partners that j reported
        no factor for.

        The 6×6 algebra keeps numpy (BLAS) for every matrix product and does the elementwise
        rest of the 2×2 and pose parts (S + R, S⁻¹, NIS, x + Kr, wrapping) on Python floats:
        the same IEEE operations on the same values, so the same bits, without ~3 µs of numpy
        dispatch each.
        """
        j = msg.src
        xi0, xi1, xi2 = i.x.tolist()
        xj0, xj1, xj2 = msg.x
        dx, dy = xj0 - xi0, xj1 - xi1  # `range_bearing`, with H = [H1 H2] built at once
        q = dx * dx + dy * dy
        if q < 1e-18:
            self.accounting.reject("robot", "geometry")
            return False, msg.x, msg.P, None
        rho = math.sqrt(q)
        H = np.array(
            [
                [-dx / rho, -dy / rho, 0.0, dx / rho, dy / rho, 0.0],
                [dy / q, -dx / q, -1.0, -dy / q, dx / q, 0.0],
            ]
        )
        z0, z1 = p.z.tolist()
        r0, r1 = z0 - rho, wrap(z1 - wrap(math.atan2(dy, dx) - xi2))  # `innovation`
        R = np.asarray(p.R, dtype=float)
        use_ci = j in i.invalid or not (msg.flags & FACTOR_VALID)
        if i.sigma.version(j) != getattr(msg, "version", 0):  # a third-party update went missing
            self.comm["gaps"] += 1
            use_ci = True
        Pii, Pjj = i.P, untri(msg.P)
        if use_ci:
            w = ci_weight(Pii, Pjj, H[:, :3], H[:, 3:], R)
            A, B, Pij = Pii / w, Pjj / (1.0 - w), np.zeros((3, 3))
            self.comm["ci"] += 1
        else:
            A, B = Pii, Pjj
            Pij = dot(i.sigma.get(j, ZERO3), np.array(msg.sigma).reshape(3, 3).T)
        prior = np.empty((6, 6))
        prior[:3, :3], prior[:3, 3:], prior[3:, :3], prior[3:, 3:] = A, Pij, Pij.T, B
        if not is_pd(prior):
            self.accounting.count("robot", "not_pd")
            return False, msg.x, msg.P, None
        PHt = dot(prior, H.T)
        (s00, s01), (s10, s11) = dot(H, PHt).tolist()  # `inv_sym2(H PHᵀ + R)`, `nis2`
        (q00, q01), (q10, q11) = R.tolist()
        i00, i01, i11 = sym2_inverse(s00 + q00, s01 + q01, s10 + q10, s11 + q11)
        d2 = r0 * (i00 * r0 + i01 * r1) + r1 * (i01 * r0 + i11 * r1)
        self.accounting.nis["robot"].append(d2)
        if not passes_gate(d2, self.config.gate):
            self.accounting.count("robot", "gated")
            return False, msg.x, msg.P, None
        K = dot(PHt, np.array([[i00, i01], [i01, i11]]))
        T = identity(6) - dot(K, H)  # `joseph`, with T kept for the third parties
        post = symmetrize(dot(dot(T, prior), T.T) + dot(dot(K, R), K.T))
        k0, k1, k2, k3, k4, k5 = dot(K, np.array([r0, r1])).tolist()
        xi = np.array([xi0 + k0, xi1 + k1, wrap(xi2 + k2)])
        xj = np.array([xj0 + k3, xj1 + k4, wrap(xj2 + k5)])
        if not (pose_ok(xi, post[:3, :3]) and pose_ok(xj, post[3:, 3:])):
            self.accounting.reject("robot", "covariance")
            return False, msg.x, msg.P, None
        i.x, i.P = xi, post[:3, :3]
        new_ids = None
        if self.third_party == "exact":  # exact also after CI: the rows are linear in the gain
            new_ids = self._notify_third_parties(i, j, T, msg, now)
        elif self.third_party != "none":
            i.scale_factors(Pii, exclude=(j,))
        i.sigma[j] = post[:3, 3:]
        i.sigma.set_version(j, 0)
        i.invalid.discard(j)
        i.last_joint_t = p.t
        self.accounting.count("robot", "fused")
        self.comm["exchanges"] += 1
        i.exchanges += 1
        return True, tuple(xj.tolist()), tri(post[3:, 3:]), new_ids

    # -- exact third-party bookkeeping (third_party="exact") -------------------------------------
    def _snapshot_rows(self, j: Agent, observer: int) -> tuple[int, np.ndarray]:
        """j's pair version with the observer and its other factors σ_jk as snapshot rows."""
        f = j.sigma
        if self.third_party != "exact":
            return 0, np.zeros(0, SNAPSHOT_ROW)
        rows = np.zeros(len(f.arr), SNAPSHOT_ROW)
        rows["id"], rows["ver"], rows["sigma"] = f.arr, f.ver, f.stack
        if j.invalid:
            rows["flags"][member(f.arr, j.invalid)] = ROW_INVALID
        return f.version(observer), _without(rows, f.ids.get(observer))

    def _notify_third_parties(self, i: Agent, j: int, T, msg, now) -> np.ndarray | None:
        """Broadcast the Schmidt rows of i and j for every third party k in one message; i
        keeps σ_ik ← I. Returns the ids of i's partners j had no factor for (None: no third
        parties, nothing sent).

        The pair's update is linear, [x_i; x_j]⁺ = T[x_i; x_j] + Kz with T = I − KH, so for k
        outside the pair the centralized (Schmidt) rows are [Σ_ik; Σ_jk]⁺ = T[Σ_ik; Σ_jk].
        Luft's step 4 instead replaces Σ_jk by Σ_jiΣ_ii⁻¹Σ_ik and drops Σ_jk⁺ for i's
        partners that j never met; in a loop that is double counting. Here k gets T and σ_ik,
        σ_jk, rebuilds Σ_ki = σ_kiσ_ikᵀ and Σ_kj, and with σ_ik = σ_jk = I afterwards keeps
        σ_ki ← Σ_ki⁺, σ_kj ← Σ_kj⁺. T is also right after a CI prior (the bound only changes K).
        """
        f = i.sigma
        theirs = msg.rows if isinstance(msg, FactorSnapshot) and len(msg.rows) else None
        if theirs is not None:
            slots_j = f.ensure(theirs["id"])  # zero factors where i had none
        js = f.ids.get(j)
        n = len(f.arr)
        if n == (js is not None):  # no third parties
            return None
        others = None if js is None else _all_but(n, js)
        if theirs is not None and others is not None and slots_j.tobytes() == others:
            # the usual case: j's rows are i's other slots in i's order, so they go in as
            # two slices around j's slot (numpy gathers and scatters of 3×3 items are slow);
            # j's row, never written, is cut below: the same bytes as the general case
            rows = np.empty(n, UPDATE_ROW)  # packed: every byte is one of the fields
            rows["id"], rows["ver_i"], rows["s_i"] = f.arr, f.ver, f.stack
            for mine, yours in ((slice(0, js), slice(0, js)), (slice(js + 1, n), slice(js, n))):
                if mine.start < mine.stop:
                    part, rows_j = rows[mine], theirs[yours]
                    part["ver_j"], part["flags"] = rows_j["ver"], rows_j["flags"]
                    part["s_j"] = rows_j["sigma"]
            if i.invalid:
                rows["flags"][member(f.arr, i.invalid)] |= ROW_INVALID
            rows = _without(rows, js)
            new = f.arr[:0]
        else:
            rows = np.zeros(n, UPDATE_ROW)  # a row per slot, j's dropped below
            rows["id"], rows["ver_i"], rows["s_i"] = f.arr, f.ver, f.stack
            if theirs is not None:
                rows["ver_j"][slots_j], rows["s_j"][slots_j] = theirs["ver"], theirs["sigma"]
                rows["flags"][slots_j] = theirs["flags"]
            if i.invalid:
                rows["flags"][member(f.arr, i.invalid)] |= ROW_INVALID
            rows = _without(rows, js)
            lacking = np.ones(n, dtype=bool)  # i's partners j reported no factor for
            if theirs is not None:
                lacking[slots_j] = False
            if js is not None:
                lacking[js] = False
            new = f.arr[lacking]
        gains = tuple(T.reshape(-1).tolist())
        self._send(ThirdPartyUpdate(i.id, BROADCAST, msg.seq, msg.t_ns, j, gains, rows), now)
        f.stack[...] = EYE3  # σ_ij and its version too: the caller sets them next
        f.ver += 1
        return new

    def _on_third_party(self, msg: ThirdPartyUpdate, now: float) -> None:
        """A broadcast of Schmidt rows: each hosted third party takes its own row (O(1) work
        per agent; the message is decoded once, as a numpy view)."""
        ids = msg.rows["id"]
        sel = np.flatnonzero(member(ids, self._robot_ids))
        if not len(sel):
            return
        T = np.array(msg.gains).reshape(6, 6)
        first, last = int(sel[0]), int(sel[-1]) + 1
        rows = msg.rows[first:last] if last - first == len(sel) else msg.rows[sel]
        s_i, s_j = np.ascontiguousarray(rows["s_i"]), np.ascontiguousarray(rows["s_j"])
        if not (np.isfinite(T).all() and np.isfinite(s_i).all() and np.isfinite(s_j).all()):
            self.comm["ignored"] += 1  # corrupt: the versions left behind will show it (gaps)
            return
        t_joint, src, partner = msg.t, msg.src, msg.partner
        for k, ver_i, ver_j, flags, si, sj in zip(
            ids[sel].tolist(), rows["ver_i"].tolist(), rows["ver_j"].tolist(),
            rows["flags"].tolist(), s_i, s_j, strict=True,
        ):  # fmt: skip
            row = _Row(now, t_joint, src, partner, ver_i, ver_j, flags, si, sj, T)
            agent = self.agents[k]
            before = self._before(agent)
            self._apply_row(agent, row, live=True)
            self._record(agent, "factors", row, None, before)

    def _apply_row(self, k: Agent, row: _Row, live: bool) -> None:
        """Take a third party's row, or mark both pairs invalid (their next exchange with k falls
        back to CI) if it cannot be trusted: k's own factors moved on since (`conflicts`: an
        exchange of k's own after t, or one open), a version does not follow on from k's
        (`gaps`: an update to k was lost or overtaken), or the row's pair was already invalid
        (`tainted`). Either way k's pair versions follow the senders'. `live=False`: a replay,
        not counted again."""
        f = k.sigma
        a, b = f.ids.get(row.src), f.ids.get(row.partner)
        if a is None or b is None:
            a, b = f.ensure(np.array([row.src, row.partner])).tolist()
        seen = [int(f.ver[a]), int(f.ver[b])]
        f.ver[a], f.ver[b] = row.ver_i + 1, row.ver_j + 1
        reason = None
        if row.t_joint < k.last_joint_t - TIME_EPS or (live and k.pending is not None):
            reason = "conflicts"
        elif seen != [row.ver_i, row.ver_j]:
            reason = "gaps"
        elif row.flags & ROW_INVALID or row.src in k.invalid or row.partner in k.invalid:
            reason = "tainted"
        if reason is not None:
            if live:
                self.comm[reason] += 1
            k.invalid.update((row.src, row.partner))
            return
        prior = np.empty((3, 6))
        prior[:, :3], prior[:, 3:] = f.stack[a] @ row.s_i.T, f.stack[b] @ row.s_j.T
        post = prior @ row.T.T  # [Σ_ki Σ_kj]⁺
        f.stack[a], f.stack[b] = post[:, :3], post[:, 3:]

    def _on_reply(self, j: Agent, msg: JointReply, now: float) -> None:
        p = j.pending
        if p is None or p.role != "observed" or p.seq != msg.seq or p.partner != msg.src:
            self.comm["ignored"] += 1
            return
        j.pending = None
        if not msg.flags & APPLIED:
            return
        x, P = np.array(msg.x), untri(msg.P)
        if not pose_ok(x, P):  # a corrupt reply: keep the belief, the factor pair is now wrong
            self.comm["ignored"] += 1
            j.invalid.add(msg.src)
            return
        live_log = p.log
        if live_log:
            j.restore(p.checkpoint)
        P_prior = j.P
        j.x, j.P = x, P
        new_ids = None
        if msg.flags & NOTIFIED:  # the observer sent the rows
            new_ids = msg.rows["id"] if isinstance(msg, FactorReply) else np.zeros(0, np.int64)
        self._observed_factors(j, msg.src, P_prior, new_ids)
        j.last_joint_t = p.t
        self._replay(j, live_log)
        j.history.clear()
        j.exchanges += 1

    def _observed_factors(self, j: Agent, observer: int, P_prior, new_ids) -> None:
        """Step 4 at the observed robot: exact mode (`new_ids` not None, the observer notified
        the third parties) σ_jk ← I and one more pair version for every partner k of j's and
        of the observer's (`new_ids`: those j had no factor for); Luft's σ_jk ← Λ_jσ_jk
        otherwise. Then σ_ji ← I and the pair's version back to 0."""
        f = j.sigma
        if new_ids is not None:
            if len(new_ids):
                f.ensure(np.asarray(new_ids, dtype=np.int64))
            if observer not in f:
                f.ensure(np.array([observer]))
            f.stack[...] = EYE3  # the observer's σ_ji too
            f.ver += 1
        else:
            if self.third_party != "none":
                j.scale_factors(P_prior, exclude=(observer,))
            j.sigma[observer] = EYE3
        f.set_version(observer, 0)
        j.invalid.discard(observer)

    def cross_covariance(self, a: int, b: int) -> np.ndarray:
        """Σ_ab = σ_ab σ_baᵀ as the two agents would rebuild it (both hosted here; tests)."""
        zero = np.zeros((3, 3))
        return self.agents[a].sigma.get(b, zero) @ self.agents[b].sigma.get(a, zero).T


def member(ids: np.ndarray, pool: Iterable[int] | np.ndarray) -> np.ndarray:
    """`np.isin(ids, pool)` for small integer pools, without isin's fixed overhead (`pool`: any
    ints, or an already sorted int array, used as is)."""
    ref = pool if isinstance(pool, np.ndarray) else np.sort(np.fromiter(pool, dtype=np.int64))
    if len(ref) <= 1:
        return ids == ref[0] if len(ref) else np.zeros(len(ids), dtype=bool)
    return ref[np.minimum(np.searchsorted(ref, ids), len(ref) - 1)] == ids


@functools.lru_cache(maxsize=64)
def _all_but(n: int, slot: int) -> bytes:
    """The int64 bytes of the slots 0..n−1 except `slot` (to compare a slot list with)."""
    return np.delete(np.arange(n, dtype=np.int64), slot).tobytes()


def _without(rows: np.ndarray, slot: int | None) -> np.ndarray:
    """`rows` less the row at `slot` (None: all of them), read-only: cut from its bytes, which
    is several times cheaper than any numpy copy of packed records."""
    if slot is None:
        return rows
    data, size = rows.tobytes(), rows.dtype.itemsize
    return np.frombuffer(data[: slot * size] + data[(slot + 1) * size :], rows.dtype)


class _Row(NamedTuple):
    """One third party k's share of a ThirdPartyUpdate, kept as a logged local event (replayed
    in arrival order `t`): sender i, its partner j, their pair versions, flags, σ_ik, σ_jk and
    the pair's T = I − KH (a tuple: one is built per row received)."""

    t: float
    t_joint: float
    src: int
    partner: int
    ver_i: int
    ver_j: int
    flags: int
    s_i: np.ndarray
    s_j: np.ndarray
    T: np.ndarray


class DCLLM(DCL):
    """DCL with private static-landmark updates (dual landmarks)."""

    name = "DCL-LM"
    uses_landmarks = True


def settle(
    nodes: Iterable[DCL], now: float, next_arrival: Callable[[], float | None] | None = None
) -> None:
    """Lockstep driver for nodes sharing one process: poll all of them at every message arrival
    up to `now` (`next_arrival`: e.g. `dcl_hil.link.InMemoryLink.next_arrival`, or a hub's),
    then at `now`; at each instant until a whole round handles nothing."""
    nodes = list(nodes)
    while True:
        t = next_arrival() if next_arrival is not None else None
        step = now if t is None or t > now else t
        while sum(node.poll(step) for node in nodes):
            pass
        if step >= now:
            return
