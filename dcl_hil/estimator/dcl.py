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

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dgesv
from scipy.optimize import minimize_scalar

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.ekf import ekf_update, inv_sym2, is_pd, joseph, nis2, passes_gate, pose_ok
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
    FACTOR_VALID,
    NODE_IDS,
    NOTIFIED,
    REPORT,
    SET,
    BeliefSnapshot,
    CrossFactor,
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
    relative_model,
    wrap,
)
from dcl_hil.estimator.team import TIME_EPS, InputClock, TeamMethod
from dcl_hil.estimator.validate import pollable

STALE = 0x04  # BeliefSnapshot flag: the observed robot has moved past t and cannot answer
BUSY = 0x08  # BeliefSnapshot flag: the observed robot has another exchange open
REFUSED = 0x10  # BeliefSnapshot flag: its belief predicted to t would not be healthy
THIRD_PARTY = ("exact", "luft", "none")  # DCL(third_party=…), estimation.md §2.1 step 4


@dataclass
class Pending:
    """An open exchange: the agent's checkpoint at t and the local events applied since."""

    role: str  # "observer" | "observed"
    partner: int
    seq: int
    t: float
    checkpoint: dict
    z: np.ndarray | None = None
    R: np.ndarray | None = None
    log: list = field(default_factory=list)
    rows: dict = field(default_factory=dict)  # exact mode: the partner's factors σ_jk, or k → I


class Factors:
    """An agent's cross-covariance factors σ_ij, stacked (M×3×3) so that the prediction and the
    Λ-scalings are one batched matmul whatever the team size."""

    def __init__(self) -> None:
        self.ids: dict[int, int] = {}
        self.stack = np.zeros((0, 3, 3))

    def get(self, j: int, default=None):
        k = self.ids.get(j)
        return default if k is None else self.stack[k]

    def __contains__(self, j: int) -> bool:
        return j in self.ids

    def __setitem__(self, j: int, value: np.ndarray) -> None:
        k = self.ids.get(j)
        if k is None:
            self.ids[j] = len(self.ids)
            self.stack = np.concatenate([self.stack, np.asarray(value, dtype=float)[None]])
        else:
            self.stack[k] = value

    def left_multiply(self, M: np.ndarray, exclude: tuple[int, ...] = ()) -> None:
        """σ_ij ← M σ_ij for every j not in `exclude`."""
        if not self.ids:
            return
        if not exclude:
            self.stack = np.matmul(M, self.stack)
            return
        keep = [self.ids[j] for j in exclude if j in self.ids]
        saved = self.stack[keep].copy()
        self.stack = np.matmul(M, self.stack)
        self.stack[keep] = saved

    def copy(self) -> Factors:
        out = Factors()
        out.ids = dict(self.ids)
        out.stack = self.stack.copy()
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
            "timeouts": 0, "ignored": 0, "conflicts": 0,
        }  # fmt: skip
        self.bytes_by_type: dict[str, int] = {}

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

    def _record(self, agent: Agent, kind: str, ev, landmark, before: dict | None) -> None:
        """Log a local event for replays; `before`: the agent's checkpoint before it."""
        if agent.pending is not None:
            agent.pending.log.append((kind, ev, landmark))
        if self.history_s > 0.0:
            h = agent.history
            h.append((ev.t, kind, ev, landmark, before))
            while h and h[0][0] < ev.t - self.history_s:
                h.pop(0)

    def _odometry(self, ev: OdometryInput) -> bool:
        agent = self.agents[ev.robot]
        before = agent.checkpoint() if self.history_s > 0.0 else None
        if not self._advance(agent.clock, ev, agent.propagate):
            return False  # not applied, so not logged for a replay either
        self._record(agent, "odometry", ev, None, before)
        return True

    def _landmark(self, ev: LandmarkObservation, landmark: np.ndarray) -> None:
        agent = self.agents[ev.robot]
        self._record(
            agent, "landmark", ev, landmark, agent.checkpoint() if self.history_s else None
        )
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
                apply_third_party(agent, ev)
            else:
                self._private(agent, ev, landmark, count=False)

    # -- the exchange ----------------------------------------------------------------------------
    def _send(self, msg, t: float) -> None:
        payload = msg.to_bytes()
        self.comm["messages"] += 1
        self.comm["bytes"] += len(payload)
        name = type(msg).__name__
        self.bytes_by_type[name] = self.bytes_by_type.get(name, 0) + len(payload)
        self.link.send(msg.src, msg.dst, payload, t)

    def _pump(self, now: float) -> int:
        handled = 0
        while True:
            batch = self.link.deliver(now)
            if not batch:
                return handled
            for t_arrival, _, dst, payload in batch:
                if dst not in self.agents:
                    raise EstimatorError(
                        f"link delivered a message for robot {dst} to the DCL hosting "
                        f"{self.robots}: give each node its own endpoint (dcl_hil.link.LinkHub)"
                    )
                handled += 1
                self._expire(t_arrival)
                try:
                    msg = decode(payload)
                except MessageFormatError:
                    self.comm["ignored"] += 1
                    continue
                handler = {
                    ObservationNotice: self._on_notice,
                    BeliefSnapshot: self._on_snapshot,
                    JointReply: self._on_reply,
                    CrossFactor: self._on_cross_factor,
                    ThirdPartyUpdate: self._on_third_party,
                }[type(msg)]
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
        i.pending = Pending("observer", ev.observed, self._seq, t, i.checkpoint(), z, ev.R)
        self._open.append(i)
        self._send(ObservationNotice(i.id, ev.observed, self._seq, t_ns), ev.t)

    def _on_notice(self, j: Agent, msg: ObservationNotice, now: float) -> None:
        t = msg.t
        flags = FACTOR_VALID if msg.src not in j.invalid else 0
        if j.pending is not None:
            flags |= BUSY
        else:
            later = [h for h in j.history if h[0] > t + TIME_EPS]
            base = later[0][4] if later else j.checkpoint()
            if t < base["clock"].t - TIME_EPS:
                flags |= STALE  # t lies before what the history covers
            else:
                log = [(kind, ev, lm) for _, kind, ev, lm, _ in later]
                j.restore(base)
                if j.predict_to(t):
                    j.pending = Pending("observed", msg.src, msg.seq, t, j.checkpoint())
                    self._open.append(j)
                    x, P = j.x.copy(), j.P.copy()
                    sigma = j.sigma.get(msg.src, np.zeros((3, 3))).copy()
                    rows = self._third_party_rows(j, msg.src)
                    j.pending.log = log
                else:
                    flags |= REFUSED  # its belief at t would not be healthy
                self._replay(j, log)
        if not flags & (BUSY | STALE | REFUSED):
            for k, s_jk in rows:  # before the snapshot: the observer needs them at the update
                self._send(CrossFactor(j.id, msg.src, msg.seq, msg.t_ns, REPORT, k, s_jk), now)
            values = {"x": tuple(x), "P": tri(P), "sigma": tuple(sigma.reshape(-1))}
        else:
            values = {}
        self._send(BeliefSnapshot(j.id, msg.src, msg.seq, msg.t_ns, flags=flags, **values), now)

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
        i.restore(p.checkpoint)
        applied, xj, Pjj, notified = self._joint(i, msg, p, now)
        self._replay(i, live_log)
        i.history.clear()
        flags = (APPLIED if applied else 0) | (NOTIFIED if notified else 0)
        reply = JointReply(i.id, msg.src, msg.seq, msg.t_ns, x=tuple(xj), P=tri(Pjj), flags=flags)
        self._send(reply, now)

    def _joint(self, i: Agent, msg: BeliefSnapshot, p: Pending, now: float):
        """Steps 3–5 at the observer; returns (applied, x_j⁺, Σ_jj⁺, third parties notified)."""
        j = msg.src
        xj, Pjj = np.array(msg.x), untri(msg.P)
        model = relative_model(i.x, xj)
        if model is None:
            self.accounting.reject("robot", "geometry")
            return False, xj, Pjj, False
        z_hat, H1, H2 = model
        r = innovation(p.z, z_hat)
        R = np.asarray(p.R, dtype=float)
        use_ci = j in i.invalid or not (msg.flags & FACTOR_VALID)
        Pii = i.P
        if use_ci:
            w = ci_weight(Pii, Pjj, H1, H2, R)
            A, B, Pij = Pii / w, Pjj / (1.0 - w), np.zeros((3, 3))
            self.comm["ci"] += 1
        else:
            A, B = Pii, Pjj
            Pij = i.sigma.get(j, np.zeros((3, 3))) @ np.array(msg.sigma).reshape(3, 3).T
        prior = np.empty((6, 6))
        prior[:3, :3], prior[:3, 3:], prior[3:, :3], prior[3:, 3:] = A, Pij, Pij.T, B
        if not is_pd(prior):
            self.accounting.count("robot", "not_pd")
            return False, xj, Pjj, False
        H = np.empty((2, 6))
        H[:, :3], H[:, 3:] = H1, H2
        PHt = prior @ H.T
        S_inv = inv_sym2(H @ PHt + R)
        d2 = nis2(r, S_inv)
        self.accounting.nis["robot"].append(d2)
        if not passes_gate(d2, self.config.gate):
            self.accounting.count("robot", "gated")
            return False, xj, Pjj, False
        K = PHt @ S_inv
        post = joseph(prior, K, H, R)
        x = np.concatenate([i.x, xj]) + K @ r
        x[2], x[5] = wrap(x[2]), wrap(x[5])
        if not (pose_ok(x[:3], post[:3, :3]) and pose_ok(x[3:], post[3:, 3:])):
            self.accounting.reject("robot", "covariance")
            return False, xj, Pjj, False
        i.x, i.P = x[:3], post[:3, :3]
        notified = False
        if self.third_party == "exact" and not use_ci:
            notified = self._notify_third_parties(i, j, K, H1, H2, p, msg, now)
        elif self.third_party != "none":
            i.scale_factors(Pii, exclude=(j,))
        i.sigma[j] = post[:3, 3:].copy()
        i.invalid.discard(j)
        i.last_joint_t = p.t
        self.accounting.count("robot", "fused")
        self.comm["exchanges"] += 1
        i.exchanges += 1
        return True, x[3:], post[3:, 3:], notified

    # -- exact third-party bookkeeping (third_party="exact") -------------------------------------
    def _third_party_rows(self, j: Agent, observer: int) -> list:
        """The observed robot's factors σ_jk (k ≠ observer) at t, for CrossFactor reports."""
        if self.third_party != "exact":
            return []
        return [
            (k, tuple(j.sigma.stack[n].reshape(-1)))
            for k, n in j.sigma.ids.items()
            if k != observer
        ]

    def _on_cross_factor(self, a: Agent, msg: CrossFactor, now: float) -> None:
        """A factor report (at the observer) or a "set σ_jk ← I" (at the observed) for the open
        exchange: kept with it until the snapshot or the reply."""
        p = a.pending
        role = "observer" if msg.kind == REPORT else "observed"
        if p is None or p.role != role or p.seq != msg.seq or p.partner != msg.src:
            self.comm["ignored"] += 1
            return
        p.rows[msg.other] = np.array(msg.sigma).reshape(3, 3)

    def _notify_third_parties(self, i: Agent, j: int, K, H1, H2, p: Pending, msg, now) -> bool:
        """The Schmidt rows of i and j for every third party k, sent to k; i keeps σ_ik ← I.

        Centralized (Schmidt) update, k outside the pair: Σ_ik⁺ = A_iΣ_ik + B_iΣ_jk and
        Σ_jk⁺ = B_jΣ_ik + A_jΣ_jk with A_i = I − K_iH_i, B_i = −K_iH_j (and i ↔ j). Luft's
        step 4 replaces Σ_jk by Σ_jiΣ_ii⁻¹Σ_ik, and drops Σ_jk⁺ for i's partners k altogether;
        in a loop that is double counting. Here k gets Mᵀ-terms built from σ_ik and σ_jk, so
        that with σ_ik = σ_jk = I afterwards the products σ_ik σ_kiᵀ are the Schmidt blocks.
        """
        others = [k for k in i.sigma.ids if k != j]
        others += [k for k in p.rows if k not in i.sigma.ids and k != i.id]
        if not others:
            return False
        zero, eye = np.zeros((3, 3)), np.eye(3)
        Ki, Kj = K[:3], K[3:]
        Ai, Bi = eye - Ki @ H1, -Ki @ H2
        Aj, Bj = eye - Kj @ H2, -Kj @ H1
        for k in others:
            s_ik, s_jk = i.sigma.get(k, zero), p.rows.get(k, zero)
            M = np.concatenate([s_ik.T @ Ai.T, s_jk.T @ Bi.T, s_ik.T @ Bj.T, s_jk.T @ Aj.T])
            self._send(ThirdPartyUpdate(i.id, k, msg.seq, msg.t_ns, j, tuple(M.reshape(-1))), now)
            i.sigma[k] = eye
            if k not in p.rows:  # j has no factor for k yet: it must hold I from now on
                self._send(
                    CrossFactor(i.id, j, msg.seq, msg.t_ns, SET, k, tuple(eye.reshape(-1))), now
                )
        return True

    def _on_third_party(self, k: Agent, msg: ThirdPartyUpdate, now: float) -> None:
        """Apply the observer's Schmidt rows, unless k's own factors moved on in the meantime
        (an exchange of its own after t, or one open): then both pairs fall back to CI."""
        if k.pending is not None or msg.t < k.last_joint_t - TIME_EPS:
            self.comm["conflicts"] += 1
            k.invalid.update((msg.src, msg.partner))
            return
        apply_third_party(k, msg)
        self._record(
            k, "factors", _Arrival(now, msg), None, k.checkpoint() if self.history_s else None
        )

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
        j.restore(p.checkpoint)
        P_prior = j.P
        j.x, j.P = x, P
        if msg.flags & NOTIFIED:  # the observer sent k its rows: σ_jk ← I for every partner k
            eye = np.eye(3)
            for k in [*j.sigma.ids, *p.rows]:
                j.sigma[k] = eye
        elif self.third_party != "none":
            j.scale_factors(P_prior, exclude=(msg.src,))
        j.sigma[msg.src] = np.eye(3)
        j.invalid.discard(msg.src)
        j.last_joint_t = p.t
        self._replay(j, live_log)
        j.history.clear()
        j.exchanges += 1

    def cross_covariance(self, a: int, b: int) -> np.ndarray:
        """Σ_ab = σ_ab σ_baᵀ as the two agents would rebuild it (both hosted here; tests)."""
        zero = np.zeros((3, 3))
        return self.agents[a].sigma.get(b, zero) @ self.agents[b].sigma.get(a, zero).T


@dataclass(frozen=True)
class _Arrival:
    """A ThirdPartyUpdate as a logged local event: replayed in arrival order."""

    t: float
    msg: ThirdPartyUpdate


def apply_third_party(k: Agent, update) -> None:
    """σ_ki ← σ_ki M1 + σ_kj M2, σ_kj ← σ_ki M3 + σ_kj M4 (i the sender, j its partner)."""
    msg = update.msg if isinstance(update, _Arrival) else update
    M1, M2, M3, M4 = np.array(msg.M).reshape(4, 3, 3)
    zero = np.zeros((3, 3))
    s_ki, s_kj = k.sigma.get(msg.src, zero), k.sigma.get(msg.partner, zero)
    new_i, new_j = s_ki @ M1 + s_kj @ M2, s_ki @ M3 + s_kj @ M4  # both from the old factors
    k.sigma[msg.src] = new_i
    k.sigma[msg.partner] = new_j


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
