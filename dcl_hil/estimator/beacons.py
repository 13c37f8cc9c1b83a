"""Pose beacons: each robot's belief, broadcast so that an observer of several robots can tell
its neighbours apart (`Observer` gates a robot detection against each neighbour's prediction).

Sending. Every `period` s (default `BEACON_PERIOD_S`, half the lidar's scan period) a robot
sends one `StateBroadcast` — its pose belief predicted to the send time with its own last input,
114 bytes — to each robot that observes it: at most (listeners · 114 / period) B/s per robot.
Copies go one per listener (dst = the listener: a Zenoh key, an `InMemoryLink` pair), so the
link's stats count every beacon byte; the payload's dst field says BROADCAST.

Prediction to a scan time t [OPEN, chosen]: constant position with a speed bound. A beacon
(x_b, P_b, t_b) gives x = x_b and P = P_b + diag((v·a)², (v·a)², (ω·a)²) with a = |t − t_b| and
(v, ω) the team's largest commanded speeds: the neighbour may have moved up to v·a in any
direction since (or until) it spoke. The gate widens with the beacon's age, lost beacons only
age it, and a neighbour never heard from is not a candidate.

`BeaconLink` wraps the node's link: the DCL agent sends and receives through it as before and
never sees a beacon (`deliver` takes them out).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

import numpy as np

from dcl_hil.estimator.errors import MessageFormatError
from dcl_hil.estimator.frontend.observer import Prediction
from dcl_hil.estimator.messages import BROADCAST, HEADER, VERSION, StateBroadcast, to_ns

BEACON_PERIOD_S = 0.2


def is_beacon(payload: bytes) -> bool:
    """Whether `payload` claims to be a StateBroadcast (by its header's version and type)."""
    return (
        len(payload) >= HEADER.size and payload[0] == VERSION and payload[1] == StateBroadcast.TYPE
    )


class BeaconLink:
    """A robot's link with its beacons split off (see the module docstring).

    `listeners`: the robots that observe this one (they get its beacons); `speed`, `turn`: the
    bounds (m/s, rad/s) of the age inflation. `counts`: sent, heard, bad (undecodable beacons,
    dropped), stale (older than the one held), bytes_sent.
    """

    def __init__(
        self,
        link,
        robot: int,
        listeners: Iterable[int],
        speed: float,
        turn: float,
        *,
        period: float = BEACON_PERIOD_S,
    ) -> None:
        self.link, self.robot = link, robot
        self.listeners = tuple(sorted(set(listeners) - {robot}))
        self.speed, self.turn, self.period = float(speed), float(turn), float(period)
        self.latest: dict[int, StateBroadcast] = {}
        self.counts: Counter[str] = Counter()
        self._next = -np.inf
        self._seq = 0

    # -- the link interface, for the agent ---------------------------------------------------
    def send(self, src: int, dst: int, payload: bytes, t: float) -> None:
        self.link.send(src, dst, payload, t)

    def deliver(self, now: float) -> list:
        """What arrived by `now`, without the beacons (they update `latest`)."""
        out = []
        for delivery in self.link.deliver(now):
            if is_beacon(delivery[3]):
                self._hear(delivery[3])
            else:
                out.append(delivery)
        return out

    def __getattr__(self, name: str):  # stats, next_arrival … of the wrapped link
        return getattr(self.link, name)

    # -- beacons -----------------------------------------------------------------------------
    def due(self, t: float) -> bool:
        """Whether a beacon is due at `t` (someone listens and `period` has passed)."""
        return bool(self.listeners) and t >= self._next

    def broadcast(self, x: np.ndarray, P: np.ndarray, t: float) -> None:
        """This robot's belief (x, P) at `t` to every listener; call when `due(t)`."""
        self._next = t + self.period
        msg = StateBroadcast(
            self.robot, BROADCAST, self._seq & 0xFFFFFFFF, to_ns(t),
            x=tuple(np.asarray(x, dtype=float).tolist()),
            P=tuple(np.asarray(P, dtype=float).ravel().tolist()),
        )  # fmt: skip
        self._seq += 1
        payload = msg.to_bytes()
        for j in self.listeners:
            self.link.send(self.robot, j, payload, t)
            self.counts["sent"] += 1
            self.counts["bytes_sent"] += len(payload)

    def _hear(self, payload: bytes) -> None:
        try:
            msg = StateBroadcast.from_bytes(payload)
        except MessageFormatError:
            self.counts["bad"] += 1
            return
        held = self.latest.get(msg.src)
        if msg.src == self.robot or (held is not None and held.t_ns >= msg.t_ns):
            self.counts["stale"] += 1
            return
        self.latest[msg.src] = msg
        self.counts["heard"] += 1

    def around(self, t: float) -> dict[int, Prediction]:
        """Every heard neighbour's predicted (x, P) at `t` (constant position, speed bound)."""
        out = {}
        for j, msg in self.latest.items():
            age = abs(t - msg.t)
            grow = np.array([self.speed * age, self.speed * age, self.turn * age]) ** 2
            P = np.asarray(msg.P, dtype=float).reshape(3, 3) + np.diag(grow)
            out[j] = (np.asarray(msg.x, dtype=float), P)
        return out
