"""`dcl-hil node` in real time: two robots' nodes against `dcl-hil emulate`, DCL over Zenoh.

Trial 3 of the paper experiment is used because robot 2 is in robot 1's view from about 1 s on
(lockstep runner: 74 robot observations in the first 10 s), so exchanges happen within seconds.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from dcl_hil.node_runtime import epoch_from_ports_file
from dcl_hil.scenario import load_scenario
from tests.conftest import REPO

pytestmark = pytest.mark.realtime

TRIAL = 3
_XY = r"\(\s*([-\d.]+),\s*([-\d.]+),[^)]*\)"
STATUS = re.compile(rf"t=\s*([\d.]+) s \| robot1 {_XY}.*?\| robot2 {_XY}")


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _cli(*args: str, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, "-m", "dcl_hil", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def _truth(emulator_out: str) -> dict[float, dict[int, tuple[float, float]]]:
    """Ground truth positions from the emulator's status lines (printed every 5 s)."""
    out = {}
    for m in STATUS.finditer(emulator_out):
        t, x1, y1, x2, y2 = map(float, m.groups())
        out[t] = {1: (x1, y1), 2: (x2, y2)}
    return out


def test_two_nodes_against_the_emulator_exchange_dcl_messages_and_track(tmp_path) -> None:
    ports_file = tmp_path / "ports.json"
    emulator = _cli(
        "emulate", "paper-experiment", "--trial", str(TRIAL), "--duration", "14",
        "--ports-file", str(ports_file),
    )  # fmt: skip
    nodes = []
    try:
        deadline = time.monotonic() + 20
        while not ports_file.exists():
            assert emulator.poll() is None, emulator.communicate()[1]
            assert time.monotonic() < deadline, "the emulator wrote no ports file"
            time.sleep(0.02)
        ports = json.loads(ports_file.read_text())
        epoch = f"{epoch_from_ports_file(ports_file):.6f}"
        p1, p2 = _free_ports(2)
        common = ["--trial", str(TRIAL), "--duration", "5", "--epoch", epoch, "--json"]
        robot1 = ["--lidar", ports["robot1"]["lidar"]["rfc2217"]]
        robot1 += ["--md49", ports["robot1"]["md49"]["rfc2217"]]
        robot1 += ["--listen", f"tcp/127.0.0.1:{p1}", "--connect", f"tcp/127.0.0.1:{p2}"]
        robot2 = ["--md49", ports["robot2"]["md49"]["pty"]]
        robot2 += ["--listen", f"tcp/127.0.0.1:{p2}", "--connect", f"tcp/127.0.0.1:{p1}"]
        nodes.append(_cli("node", "--robot", "1", *robot1, *common))
        nodes.append(_cli("node", "--robot", "2", *robot2, *common))
        results = [node.communicate(timeout=30) for node in nodes]
        emulator.send_signal(signal.SIGINT)  # the nodes are done: end the bench early
        emu_out, emu_err = emulator.communicate(timeout=20)
    finally:
        for proc in [*nodes, emulator]:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    for node, (_, err) in zip(nodes, results, strict=True):
        assert node.returncode == 0, err
    est = {
        r: [json.loads(line) for line in out.splitlines()] for r, (out, _) in enumerate(results, 1)
    }

    initial = load_scenario("paper-experiment").trials[TRIAL].initial
    truth = _truth(emu_out + emu_err)
    assert 5.0 in truth, emu_out + emu_err
    for rid, rows in est.items():
        assert len(rows) >= 20  # ~6 Hz odometry for ~5 s
        assert all(r["robot"] == rid for r in rows)
        t = np.array([r["t"] for r in rows])
        xy = np.array([[r["x"], r["y"]] for r in rows])
        assert np.all(np.diff(t) > 0)
        # started from the trial's known pose, and moving along the commanded profile
        pose0 = initial[f"robot{rid}"]
        assert np.hypot(*(xy[0] - (pose0.x, pose0.y))) < 1.0
        assert np.hypot(*(xy[-1] - xy[0])) > 0.3
        # at the emulator's t = 5 s status the estimate is where the robot really is
        k = int(np.argmin(abs(t - 5.0)))
        assert abs(t[k] - 5.0) < 0.2, (rid, t[0], t[-1])
        assert np.hypot(*(xy[k] - truth[5.0][rid])) < 0.25, (rid, xy[k], truth[5.0][rid])
        assert all(np.all(np.array(r["cov"]) > 0) for r in rows)

    last1, last2 = est[1][-1], est[2][-1]
    # robot 1 saw robot 2 and completed exchanges through the link; robot 2 answered them
    assert last1["robot_observations"] >= 1
    assert last1["exchanges"] >= 1 and last1["fused"].get("robot", 0) >= 1
    assert last1["received"] >= 1 and last2["received"] >= 1 and last2["sent"] >= 1
    assert last2["received"] >= last1["exchanges"]  # a notice and a reply per exchange
    assert last1["fused"].get("landmark", 0) >= 1


def test_bad_arguments_exit_2_and_dead_devices_exit_1(tmp_path) -> None:
    two = _cli("node", "--robot", "1", "--md49", "loop://", "--can", "virtual:x")
    assert two.wait(20) == 2
    unknown = _cli("node", "--robot", "7", "--md49", "loop://")
    _, err = unknown.communicate(timeout=20)
    assert unknown.returncode == 2 and "--robot" in err and "Traceback" not in err
    no_lidar = _cli("node", "--robot", "2", "--lidar", "loop://", "--md49", "loop://")
    _, err = no_lidar.communicate(timeout=20)
    assert no_lidar.returncode == 2 and "--lidar" in err
    (port,) = _free_ports(1)
    dead = _cli(
        "node", "--robot", "1", "--md49", str(tmp_path / "no-such-tty"),
        "--listen", f"tcp/127.0.0.1:{port}",
    )  # fmt: skip
    _, err = dead.communicate(timeout=20)
    assert dead.returncode == 1 and "MD49" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
