"""Two processes on loopback exchange payload bytes through ZenohLink (bounded, a few seconds)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dcl_hil.errors import ConfigError
from dcl_hil.link.zenoh_link import ZenohLink, loopback_endpoints

ROOT = Path(__file__).resolve().parents[1]

# Robot 2's process: echo every message back to its sender, reversed, until b"quit".
ECHO = textwrap.dedent(
    """
    import sys, time
    from dcl_hil.link.zenoh_link import ZenohLink
    port_self, port_peer = int(sys.argv[1]), int(sys.argv[2])
    with ZenohLink([2], listen=[f"tcp/127.0.0.1:{port_self}"],
                   connect=[f"tcp/127.0.0.1:{port_peer}"]) as link:
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            for _, src, dst, payload in link.deliver(time.monotonic()):
                if payload == b"quit":
                    sys.exit(0)
                link.send(dst, src, payload[::-1], time.monotonic())
            time.sleep(0.005)
    sys.exit(3)
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(link: ZenohLink, n: int, timeout: float) -> list:
    got: list = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        got += link.deliver(time.monotonic())
        time.sleep(0.005)
    return got


@pytest.mark.realtime
@pytest.mark.parametrize("impaired", [False, True])
def test_two_processes_exchange_bytes_over_loopback(impaired: bool) -> None:
    p1, p2 = _free_port(), _free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = subprocess.Popen([sys.executable, "-c", ECHO, str(p2), str(p1)], cwd=ROOT, env=env)
    impairment = {"latency_s": 0.2} if impaired else None
    try:
        with ZenohLink(
            [1],
            listen=[f"tcp/127.0.0.1:{p1}"],
            connect=[f"tcp/127.0.0.1:{p2}"],
            impairment=impairment,
        ) as link:
            pong: list = []
            deadline = time.monotonic() + 10.0
            while not pong and time.monotonic() < deadline:  # until the peers have met
                link.send(1, 2, b"ping", time.monotonic())
                pong = _wait_for(link, 1, 0.1)
            assert pong, "no reply from the echo process within 10 s"
            _wait_for(link, 1000, 0.3)  # drain duplicate pongs
            payloads = [
                bytes(range(256)),
                b"",
                b"\x00" * 364,
                *(bytes([k]) * k for k in range(1, 20)),
            ]
            sent_at = {}
            for p in payloads:
                sent_at[p[::-1]] = time.monotonic()
                link.send(1, 2, p, time.monotonic())
            got = _wait_for(link, len(payloads), 10.0)
            assert [(s, d) for _, s, d, _ in got] == [(2, 1)] * len(payloads)
            assert [g[3] for g in got] == [p[::-1] for p in payloads]
            if impaired:  # the model's 0.2 s come on top of the real transfer
                assert all(a - sent_at[p] >= 0.2 for a, _, _, p in got)
                assert link.impairment.stats.total().delivered_msgs >= len(payloads)
            assert link.stats[(1, 2)].offered_bytes >= sum(map(len, payloads))
            assert link.stats[(2, 1)].delivered_msgs >= len(payloads)
            link.send(1, 2, b"quit", time.monotonic())
            assert child.wait(timeout=10) == 0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


def test_loopback_endpoints_and_bad_endpoint() -> None:
    assert loopback_endpoints(2, [1, 2, 3], base_port=7000) == (
        ["tcp/127.0.0.1:7002"],
        ["tcp/127.0.0.1:7001"],
    )
    with pytest.raises(ConfigError, match=r"link\.zenoh\.connect"):
        ZenohLink([1], connect=["127.0.0.1:7447"])


@pytest.mark.realtime
def test_robots_in_one_process_reach_each_other_without_endpoints() -> None:
    with (
        ZenohLink([1, 2], impairment={"outages": [[0.0, 1e12]]}) as blocked,
        ZenohLink([3, 4]) as link,
    ):
        link.send(3, 4, b"hi", time.monotonic())
        blocked.send(1, 2, b"lost", time.monotonic())
        got = _wait_for(link, 1, 5.0)
        assert [(s, d, p) for _, s, d, p in got] == [(3, 4, b"hi")]
        time.sleep(0.2)
        assert blocked.deliver(time.monotonic()) == []
        assert blocked.impairment.stats[(1, 2)].dropped_msgs["outage"] == 1
