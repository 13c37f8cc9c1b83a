"""CCL and CCL-LM as they would be deployed: robots stream raw data to a central estimator.

Every robot uploads each odometry input (`OdometryUpload`) and each detection it makes
(`DetectionUpload`: a landmark, or another robot by id) over `link` to the centre, at the event's
time; the centre decodes the bytes back into events and runs the joint EKF of `joint.py` on what
has arrived. So the centre suffers the link's latency and loss, and its estimate of robot r at t
is what it knows at t: `estimate(r, t)` first takes in every upload that has arrived by t.

    m = create("CCL-DEPLOYED", initial, t0, cfg, link=InMemoryLink(LinkConfig(...)),
               late="reprocess", centre=0, horizon_s=2.0)
    for ev in events:
        m.process(ev)             # the robot uploads; then the centre polls the link at ev.t
    m.flush(t_end)                # take in what is still in flight by t_end
    x, P = m.estimate(1, t)

Where the centre lives (`centre`, a node id): [OPEN, chosen] default 0, a separate machine (a base
station) that every robot reaches over the link. With `centre` = a robot id the centre runs on that
robot: its own uploads are handed over locally (no bytes on the link, no delay).

Late data (`late`), an upload whose stamp is older than what the centre has already fused:
- "drop": an upload older than the centre's filter time of a robot it involves (the observer and
  the observed for a robot detection) is dropped and counted "late". One stamped at the filter
  time itself is fused (its prediction step is empty). Data arriving out of order but not older
  than the filter time are fused against the current (possibly already updated) prior; those
  are counted as `out_of_order` in `comm_stats` (e.g. robot 2's odometry stamped t arriving
  after robot 1's detection of robot 2 at t: the interval up to t was already predicted with
  robot 2's previous input).
- "reprocess": buffered re-processing. The centre keeps its received uploads in time order, each
  with the filter state before it, for `horizon_s` seconds behind the newest stamp. A late upload
  is inserted at its place, the state before it restored and every later upload re-run, so late
  data are fused as if they had arrived in order. Only an upload older than the horizon is
  dropped ("late"). [OPEN, chosen] `horizon_s` = 2 s: far beyond the WiFi presets' delays, so
  only data held up by an outage are dropped; the buffer costs one 3N×3N copy per upload.
  Order at equal stamps: odometry, then landmark, then robot detections, then by robot and
  sequence number (odometry stamped t covers the interval ending at t, so it goes first).

Split across processes, a robot sends `upload(event, seq, centre).to_bytes()` and the centre's
process feeds what its link delivers to `CCLCentre.receive(payload)`; `DeployedCCL` is both ends
in one process (lockstep), with the team-method interface.

Accounting: every event handed to `process` counts once, under "received" and one outcome: at the
robot ("unused": the method does not use it, nothing sent; "unknown": not a team robot, or a
target the centre does not know; "rejected": refused by `validate`, as every method refuses it,
or stamped more than `validate.MAX_STEP_S` past the robot's newest upload), at the centre
(fused, gated, rejected, late, …), or "lost" (sent, not received by the centre: dropped by the
link or still in flight). Bytes are the messages' real encoding (`comm_stats`).

The link must be this method's own (or a `dcl_hil.link.LinkHub` endpoint for the centre): a
delivery addressed to any other node raises.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.ekf import OUTCOMES, Accounting
from dcl_hil.estimator.errors import EstimatorError
from dcl_hil.estimator.events import (
    Event,
    FilterConfig,
    LandmarkObservation,
    OdometryInput,
    RobotObservation,
)
from dcl_hil.estimator.joint import JointEKF
from dcl_hil.estimator.link import DirectLink
from dcl_hil.estimator.messages import (
    NODE_IDS,
    TARGET_IDS,
    DetectionUpload,
    OdometryUpload,
    decode,
    is_node_id,
    to_ns,
)
from dcl_hil.estimator.team import TIME_EPS
from dcl_hil.estimator.validate import check_query_time, event_fault, pollable, step_fault

LATE_POLICIES = ("drop", "reprocess")
_RANK = {OdometryInput: 0, LandmarkObservation: 1, RobotObservation: 2}
_KIND = {OdometryInput: "odometry", LandmarkObservation: "landmark", RobotObservation: "robot"}


def upload(event: Event, seq: int, centre: int) -> OdometryUpload | DetectionUpload:
    """The message a robot streams to the centre for one of its events."""
    if isinstance(event, OdometryInput):
        t_ns = to_ns(event.t)
        return OdometryUpload(event.robot, centre, seq, t_ns, v=event.v, w=event.w)
    return DetectionUpload.from_event(event, seq, centre)


def event_from(msg: OdometryUpload | DetectionUpload) -> Event:
    """The event an upload carries, as the centre rebuilds it."""
    t = msg.t
    if isinstance(msg, OdometryUpload):
        return OdometryInput(msg.src, t, msg.v, msg.w)
    R = np.array([[msg.R[0], msg.R[1]], [msg.R[1], msg.R[2]]])
    if msg.kind == DetectionUpload.LANDMARK:
        return LandmarkObservation(msg.src, t, msg.target, msg.range, msg.bearing, R)
    return RobotObservation(msg.src, msg.target, t, msg.range, msg.bearing, R)


@dataclass(slots=True)
class _Entry:
    key: tuple
    event: Event
    state: dict  # the filter before this event


class CCLCentre:
    """The central estimator: fuses decoded uploads into a joint EKF under a late-data policy."""

    def __init__(
        self,
        initial: Mapping[int, tuple[np.ndarray, np.ndarray]],
        t0: float,
        config: FilterConfig | None = None,
        *,
        use_landmarks: bool = False,
        late: str = "drop",
        horizon_s: float = 2.0,
        cross0: Mapping[tuple[int, int], np.ndarray] | None = None,
    ) -> None:
        if late not in LATE_POLICIES:
            raise ConfigError("late", f"{late!r} is not one of {list(LATE_POLICIES)}")
        if not horizon_s > 0:
            raise ConfigError("horizon_s", f"must be > 0, got {horizon_s!r}")
        self.filter = JointEKF(initial, t0, config, use_landmarks=use_landmarks, cross0=cross0)
        self.late = late
        self.horizon_s = float(horizon_s)
        self.dropped_late = dict.fromkeys(_KIND.values(), 0)
        self.received = dict.fromkeys(_KIND.values(), 0)
        self.rollbacks = 0
        self.rerun = 0
        self.out_of_order = 0  # "drop": fused after a later upload about the same robot
        self._newest: dict[int, tuple] = {}  # robot -> newest key fused about it ("drop")
        self._buffer: list[_Entry] = []
        self._floor: tuple | None = None  # key of the newest upload no longer buffered

    # -- state ---------------------------------------------------------------------------------
    def _checkpoint(self) -> dict:
        f = self.filter
        return {
            "X": f.X.copy(),
            "P": f.P.copy(),
            "clocks": {r: c.copy() for r, c in f.clocks.items()},
            "counts": {k: dict(v) for k, v in f.accounting.counts.items()},
            "reasons": {k: dict(v) for k, v in f.accounting.reasons.items()},
            "nis": {k: len(v) for k, v in f.accounting.nis.items()},
        }

    def _restore(self, state: dict) -> None:
        f = self.filter
        f.X, f.P = state["X"].copy(), state["P"].copy()
        f.clocks = {r: c.copy() for r, c in state["clocks"].items()}
        f.accounting.counts.clear()
        for kind, counts in state["counts"].items():
            f.accounting.counts[kind].update(counts)
        f.accounting.reasons.clear()
        for kind, reasons in state["reasons"].items():
            f.accounting.reasons[kind].update(reasons)
        for kind, values in f.accounting.nis.items():
            del values[state["nis"].get(kind, 0) :]

    # -- intake --------------------------------------------------------------------------------
    def receive(self, payload: bytes) -> None:
        """One upload's bytes, as they arrived."""
        msg = decode(payload)
        if not isinstance(msg, OdometryUpload | DetectionUpload):
            raise EstimatorError(f"the CCL centre received a {type(msg).__name__}")
        ev = event_from(msg)
        self.received[_KIND[type(ev)]] += 1
        key = (msg.t_ns, _RANK[type(ev)], msg.src, msg.seq)
        if self.late == "drop":
            self._drop_or_fuse(key, ev)
        else:
            self._reprocess(key, ev)

    def _drop_or_fuse(self, key: tuple, ev: Event) -> None:
        robots = (ev.observer, ev.observed) if isinstance(ev, RobotObservation) else (ev.robot,)
        clocks, newest = self.filter.clocks, self._newest
        for r in robots:
            if r in clocks and ev.t < clocks[r].t - TIME_EPS:
                self.dropped_late[_KIND[type(ev)]] += 1
                return
        if any([key < newest.get(r, key) for r in robots]):
            self.out_of_order += 1
        for r in robots:
            newest[r] = max(key, newest.get(r, key))
        self.filter.process(ev)

    def _reprocess(self, key: tuple, ev: Event) -> None:
        buf = self._buffer
        if self._floor is not None and key < self._floor:
            self.dropped_late[_KIND[type(ev)]] += 1
            return
        k = bisect.bisect_right(buf, key, key=lambda e: e.key)
        if k == len(buf):
            buf.append(_Entry(key, ev, self._checkpoint()))
            self.filter.process(ev)
        else:
            self.rollbacks += 1
            self._restore(buf[k].state)
            buf.insert(k, _Entry(key, ev, buf[k].state))
            for entry in buf[k:]:
                if entry is not buf[k]:
                    entry.state = self._checkpoint()
                    self.rerun += 1
                self.filter.process(entry.event)
        newest = buf[-1].event.t
        while len(buf) > 1 and buf[0].event.t < newest - self.horizon_s:
            self._floor = buf.pop(0).key

    def counts(self) -> dict[str, dict[str, int]]:
        """Outcome counts of what arrived: the filter's, plus the uploads dropped as late."""
        out = {kind: dict.fromkeys(OUTCOMES, 0) for kind in _KIND.values()}
        for kind, counts in self.filter.accounting.counts.items():
            out[kind].update(counts)
        for kind, n in self.dropped_late.items():
            out[kind]["received"] += n
            out[kind]["late"] += n
        return out


class DeployedCCL:
    """The robots' streaming plus the `CCLCentre`, over one link (the team interface)."""

    name = "CCL-DEPLOYED"
    uses_link = True
    uses_robots = True
    uses_landmarks = False

    def __init__(
        self,
        initial: Mapping[int, tuple[np.ndarray, np.ndarray]],
        t0: float,
        config: FilterConfig | None = None,
        *,
        use_landmarks: bool | None = None,
        link=None,
        late: str = "drop",
        centre: int = 0,
        horizon_s: float = 2.0,
        cross0: Mapping[tuple[int, int], np.ndarray] | None = None,
    ) -> None:
        if use_landmarks is not None:
            self.uses_landmarks = bool(use_landmarks)
        if not (all(map(is_node_id, initial)) and is_node_id(centre)):
            raise ConfigError("initial", f"robot and centre ids must lie in 0..{NODE_IDS[-1]}")
        self.centre = CCLCentre(
            initial, t0, config, use_landmarks=self.uses_landmarks, late=late,
            horizon_s=horizon_s, cross0=cross0,
        )  # fmt: skip
        self.config = self.centre.filter.config
        if self.uses_landmarks and not all(k in TARGET_IDS for k in self.config.landmarks):
            raise ConfigError("landmarks", f"ids must lie in 0..{TARGET_IDS[-1]} to be uploaded")
        self.initial = self.centre.filter.initial
        self.robots = self.centre.filter.robots
        self.t0 = float(t0)
        self.centre_id = int(centre)
        self.link = link if link is not None else DirectLink()
        self._polled = self.t0  # the newest event time the link was polled at
        self._robot_side = Accounting()  # received / unused / unknown / rejected, at the robots
        self._seq = dict.fromkeys(self.robots, 0)
        self._stamp = dict.fromkeys(self.robots, self.t0)  # each robot's newest upload stamp
        self.comm: dict[str, int] = {"messages": 0, "bytes": 0, "local_messages": 0}
        self.bytes_by_type: dict[str, int] = {}

    # -- the robots ----------------------------------------------------------------------------
    def process(self, event: Event) -> None:
        """The event's robot uploads it (if the method uses it); the centre then polls."""
        kind = _KIND.get(type(event))
        if kind is None:
            raise TypeError(f"not an estimator event: {event!r}")
        acc = self._robot_side
        acc.count(kind, "received")
        src = event.observer if isinstance(event, RobotObservation) else event.robot
        allowed = self.config.landmark_robots
        if kind == "landmark" and (
            not self.uses_landmarks or (allowed is not None and src not in allowed)
        ):
            acc.count(kind, "unused")
        elif src not in self._seq or not self._target_known(event):
            acc.count(kind, "unknown")
        elif reason := event_fault(event) or step_fault(event.t, self._stamp[src]):
            acc.reject(kind, reason)  # what it could not encode, or a broken clock
        else:
            self._stamp[src] = max(self._stamp[src], event.t)
            self._seq[src] = (self._seq[src] + 1) & 0xFFFFFFFF
            payload = upload(event, self._seq[src], self.centre_id).to_bytes()
            if src == self.centre_id:  # the centre runs on this robot
                self.comm["local_messages"] += 1
                self.centre.receive(payload)
            else:
                self.comm["messages"] += 1
                self.comm["bytes"] += len(payload)
                name = "OdometryUpload" if kind == "odometry" else "DetectionUpload"
                self.bytes_by_type[name] = self.bytes_by_type.get(name, 0) + len(payload)
                self.link.send(src, self.centre_id, payload, event.t)
        if pollable(event.t, self._polled):
            self._polled = max(self._polled, event.t)
            self.poll(event.t)

    def _target_known(self, event: Event) -> bool:
        """A detection's target is a team robot or a landmark of the map (what the centre knows)."""
        if isinstance(event, RobotObservation):
            return event.observed in self._seq
        if isinstance(event, LandmarkObservation):
            return self.config.landmark_array(event.landmark) is not None
        return True

    # -- the centre ----------------------------------------------------------------------------
    def poll(self, now: float) -> int:
        """Hand the centre every upload that has arrived by `now`; returns how many."""
        batch = self.link.deliver(now)
        for _, _, dst, payload in batch:
            if dst != self.centre_id:
                raise EstimatorError(
                    f"link delivered a message for node {dst} to the CCL centre "
                    f"(node {self.centre_id}): give the method its own link or a LinkHub endpoint"
                )
            self.centre.receive(payload)
        return len(batch)

    def flush(self, now: float) -> None:
        """End of data: take in what has arrived by `now`."""
        self.poll(now)

    def estimate(self, robot: int, t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The centre's belief of `robot` at t: what has arrived by t, predicted to t."""
        if t is not None:
            check_query_time(t, self.centre.filter.filter_time(robot))
            self.poll(t)
        return self.centre.filter.estimate(robot, t)

    def covariance(self, a: int, b: int) -> np.ndarray:
        return self.centre.filter.covariance(a, b)

    @property
    def accounting(self) -> Accounting:
        """Every event once: robot-side outcomes, the centre's, and "lost" on the link."""
        out = Accounting()
        centre = self.centre.counts()
        for kind in _KIND.values():
            robot_side = self._robot_side.counts[kind]
            counts = out.counts[kind]
            counts.update({k: v for k, v in centre[kind].items() if k != "received"})
            counts["received"] = robot_side["received"]
            for outcome in ("unused", "unknown", "rejected"):
                counts[outcome] += robot_side[outcome]
            refused = sum(robot_side[k] for k in ("unused", "unknown", "rejected"))
            counts["lost"] = robot_side["received"] - refused - centre[kind]["received"]
            for side in (self._robot_side, self.centre.filter.accounting):
                for reason, n in side.reasons.get(kind, {}).items():
                    out.reasons[kind][reason] += n
        for kind, values in self.centre.filter.accounting.nis.items():
            out.nis[kind] = list(values)
        return out

    def comm_stats(self) -> dict[str, float]:
        c = self.centre
        return {
            "upload_messages": self.comm["messages"],
            "upload_bytes": self.comm["bytes"],
            "local_messages": self.comm["local_messages"],
            "received": sum(c.received.values()),
            "late": sum(c.dropped_late.values()),
            "out_of_order": c.out_of_order,
            "rollbacks": c.rollbacks,
            "rerun": c.rerun,
            **{f"bytes_{k}": v for k, v in self.bytes_by_type.items()},
        }


class DeployedCCLLM(DeployedCCL):
    """Deployed CCL with static landmarks (the robots also stream landmark detections)."""

    name = "CCL-LM-DEPLOYED"
    uses_landmarks = True
