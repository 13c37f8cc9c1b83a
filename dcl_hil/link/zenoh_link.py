"""The `Link` between processes and machines over Zenoh (peer mode), in real time.

Each process opens one Zenoh peer session for the robots it hosts (`local`). A message from src to
dst is put on key `<prefix>/<dst>/<src>` with the payload bytes unchanged and an 8-byte attachment
holding the sender's time t (little-endian float64), and a process subscribes to `<prefix>/<r>/*`
for each local robot r and to `<prefix>/65535/*`, the broadcast address (DCL's third-party rows:
every process receives each broadcast once, its own included). Defaults are those of a bench:
multicast scouting off, explicit `tcp/127.0.0.1:PORT` endpoints (`loopback_endpoints`); on a
robot team pass the team's `tcp/<ip>:<port>` endpoints instead.

[OPEN, chosen] The impairment model, when given, is applied on the receiving side: each arriving
message is offered to an `InMemoryLink` at its arrival time on this process's clock, and
`deliver(now)` returns what that model lets through by `now`. So a bench can emulate bad WiFi
between real processes; Zenoh's own (reliable TCP) delivery comes on top of the model's delays.

Arrival times are `clock()` (default `time.monotonic`, system-wide on Linux, so the delay counters
are meaningful between processes on one host). Zenoh callbacks run on Zenoh's threads; they only
append to a deque that `deliver` drains on the caller's thread.
"""

from __future__ import annotations

import json
import struct
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import zenoh

from dcl_hil.errors import ConfigError
from dcl_hil.estimator.messages import BROADCAST
from dcl_hil.link.config import LinkConfig
from dcl_hil.link.memory import Delivery, InMemoryLink
from dcl_hil.link.stats import LinkStats

_T = struct.Struct("<d")
DEFAULT_BASE_PORT = 7447


def loopback_endpoints(
    robot: int, robots: Sequence[int], base_port: int = DEFAULT_BASE_PORT
) -> tuple[list[str], list[str]]:
    """(listen, connect) for a process hosting `robot` on one host: robot r listens on
    tcp/127.0.0.1:(base_port + r) and connects to every robot with a smaller id."""
    listen = [f"tcp/127.0.0.1:{base_port + robot}"]
    connect = [f"tcp/127.0.0.1:{base_port + r}" for r in robots if r < robot]
    return listen, connect


def _check_endpoints(endpoints: Iterable[str], name: str) -> list[str]:
    out = list(endpoints)
    for e in out:
        if not isinstance(e, str) or "/" not in e:
            raise ConfigError(name, f"expected endpoints like 'tcp/127.0.0.1:7448', got {e!r}")
    return out


class ZenohLink:
    """`Link` over a Zenoh peer session; use as a context manager or call `close()`."""

    def __init__(
        self,
        local: Iterable[int],
        *,
        listen: Iterable[str] = (),
        connect: Iterable[str] = (),
        key_prefix: str = "dcl_hil/link",
        multicast_scouting: bool = False,
        impairment: LinkConfig | str | dict | None = None,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.local = tuple(local)
        self.key_prefix = key_prefix.rstrip("/")
        self.clock = clock
        self.stats = LinkStats()
        self.impairment = None if impairment is None else InMemoryLink(impairment, seed=seed)
        listen_eps = _check_endpoints(listen, "link.zenoh.listen")
        connect_eps = _check_endpoints(connect, "link.zenoh.connect")
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
        conf.insert_json5("listen/endpoints", json.dumps(listen_eps))
        conf.insert_json5("connect/endpoints", json.dumps(connect_eps))
        self._inbox: deque[tuple[float, int, int, bytes, float]] = deque()
        self._ready: list[Delivery] = []
        self._session = zenoh.open(conf)
        self._publishers: dict[tuple[int, int], Any] = {}
        self._subscribers = [
            self._session.declare_subscriber(f"{self.key_prefix}/{r}/*", self._on_sample)
            for r in (*self.local, BROADCAST)
        ]

    def _on_sample(self, sample: Any) -> None:
        t_rx = self.clock()
        *_, dst, src = str(sample.key_expr).split("/")
        att = sample.attachment
        t_sent = _T.unpack(att.to_bytes())[0] if att is not None else t_rx
        self._inbox.append((t_rx, int(src), int(dst), sample.payload.to_bytes(), t_sent))

    def send(self, src: int, dst: int, payload: bytes, t: float) -> None:
        """Put `payload` for robot `dst` (in whichever process hosts it); `t` is the send time."""
        payload = bytes(payload)
        pub = self._publishers.get((src, dst))
        if pub is None:
            pub = self._session.declare_publisher(f"{self.key_prefix}/{dst}/{src}")
            self._publishers[(src, dst)] = pub
        self.stats[(src, dst)].offer(len(payload))
        pub.put(payload, attachment=_T.pack(t))

    def deliver(self, now: float) -> list[Delivery]:
        """Messages for local robots received (and let through by the model) by `now`."""
        while self._inbox:
            t_rx, src, dst, payload, t_sent = self._inbox.popleft()
            self.stats[(src, dst)].deliver(len(payload), t_rx - t_sent)
            if self.impairment is not None:
                self.impairment.send(src, dst, payload, t_rx)
            else:
                self._ready.append((t_rx, src, dst, payload))
        if self.impairment is not None:
            return self.impairment.deliver(now)
        due = [d for d in self._ready if d[0] <= now]
        self._ready = [d for d in self._ready if d[0] > now]
        return due

    def close(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        self._session.close()

    def __enter__(self) -> ZenohLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
