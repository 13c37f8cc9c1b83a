"""`dcl-hil node` in real time: two robots' nodes against `dcl-hil emulate`, DCL over Zenoh.

Trial 3 of the paper experiment is used because robot 2 is in robot 1's view from about 1 s on
(lockstep runner: 74 robot observations in the first 10 s), so exchanges happen within seconds.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml

from dcl_hil.scenario import SCENARIO_DIR
from tests.conftest import REPO

pytestmark = pytest.mark.realtime

TRIAL = 3
NODE1_S = 8  # robot 1's node runs this long [s]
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


def _free_base_port() -> int:
    """A base port B with B+1 and B+2 free: the nodes' default endpoints are B + robot id."""
    for _ in range(50):
        (port,) = _free_ports(1)
        try:
            with socket.socket() as s:
                s.bind(("127.0.0.1", port + 1))
        except OSError:
            continue
        return port - 1
    raise RuntimeError("no two consecutive free ports on 127.0.0.1")


def readme_recipe() -> list[list[str]]:
    """The `dcl-hil` commands of the README's bench recipe for two nodes, as argument lists."""
    text = (REPO / "README.md").read_text()
    section = text[text.index("## The node, on the bench and on a robot") :]
    start = section.index("```bash") + len("```bash")
    block = section[start : section.index("```", start)]
    lines = [line.rstrip(" &") for line in block.splitlines() if line.startswith("dcl-hil ")]
    return [shlex.split(line)[1:] for line in lines]


def _cli(*args: str, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    options = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, **kwargs}
    return subprocess.Popen(
        [sys.executable, "-m", "dcl_hil", *args], cwd=REPO, env=env, text=True, **options
    )


def _first_line(proc: subprocess.Popen, timeout: float) -> str:
    """The first stdout line of `proc` (its loop is running: SIGTERM now ends it cleanly)."""
    box: list[str] = []
    reader = threading.Thread(target=lambda: box.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    return box[0] if box else ""


def _truth(emulator_out: str) -> dict[float, dict[int, tuple[float, float]]]:
    """Ground truth positions from the emulator's status lines (printed every 5 s)."""
    out = {}
    for m in STATUS.finditer(emulator_out):
        t, x1, y1, x2, y2 = map(float, m.groups())
        out[t] = {1: (x1, y1), 2: (x2, y2)}
    return out


@pytest.mark.parametrize("encoders2", ["md49", "can"])
def test_the_readme_recipe_runs_two_nodes_that_exchange_dcl_messages_and_track(
    tmp_path, encoders2: str
) -> None:
    """The README's commands as they stand (ports file, no URL or epoch to fill in), with a
    duration, JSON output and free Zenoh ports added. Robot 1: lidar + MD49 over RFC 2217;
    robot 2: its MD49, or its CAN tick node behind the emulator's SLCAN adapter (then the
    emulator's autopilot drives it). Robot 2's node runs without --duration and is stopped with
    SIGTERM once robot 1's has finished."""
    emulate, node1, node2 = readme_recipe()
    assert emulate[0] == "emulate" and node1[0] == node2[0] == "node"
    assert "--trial" in emulate and emulate[emulate.index("--trial") + 1] == str(TRIAL)
    ports_file = tmp_path / "ports.json"

    def local(args: list[str]) -> list[str]:
        return [str(ports_file) if a == "ports.json" else a for a in args]

    emulate, node1, node2 = local(emulate), local(node1), local(node2)
    if encoders2 == "can":
        data = yaml.safe_load((SCENARIO_DIR / "paper-experiment.yaml").read_text())
        data["robots"][1]["encoders"]["transport"] = "can"
        scenario = str(tmp_path / "paper-can.yaml")
        pathlib.Path(scenario).write_text(yaml.safe_dump(data))
        emulate = [scenario if a == "paper-experiment" else a for a in emulate]
        node1, node2 = [*node1, "--scenario", scenario], [*node2, "--scenario", scenario]
    # the bench is ended early (SIGINT) once the nodes are done; its duration only bounds a hang,
    # and must outlast slow node start-ups on a loaded machine
    emulator = _cli(*emulate, "--duration", "60")
    nodes = []
    try:
        common = ["--base-port", str(_free_base_port()), "--json"]
        # 8 s: robot 1's estimates always span one of the emulator's 5 s status times
        nodes.append(_cli(*node1, *common, "--duration", str(NODE1_S)))
        nodes.append(_cli(*node2, *common, stderr=(tmp_path / "node2.err").open("w")))
        first2 = _first_line(nodes[1], 40)  # on a loaded machine a node may start slowly
        started2 = time.monotonic()
        results = [nodes[0].communicate(timeout=40)]
        # robot 2 ran at least as long as robot 1, however late it started
        time.sleep(max(0.0, NODE1_S + 0.5 - (time.monotonic() - started2)))
        nodes[1].send_signal(signal.SIGTERM)
        out2, _ = nodes[1].communicate(timeout=20)
        results.append((first2 + out2, (tmp_path / "node2.err").read_text()))
        emulator.send_signal(signal.SIGINT)  # the nodes are done: end the bench early
        try:
            emu_out, emu_err = emulator.communicate(timeout=20)
        except subprocess.TimeoutExpired:  # seen in CI late in the realtime run, never alone
            emulator.send_signal(signal.SIGTERM)  # the loop's own stop (emulator/realtime.py)
            emu_out, emu_err = emulator.communicate(timeout=20)
    finally:
        for proc in [*nodes, emulator]:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    ports = json.loads(ports_file.read_text())
    assert ("can" in ports["robot2"]) == (encoders2 == "can")
    for node, (_, err) in zip(nodes, results, strict=True):
        assert node.returncode == 0, err
    est = {
        r: [json.loads(line) for line in out.splitlines()] for r, (out, _) in enumerate(results, 1)
    }

    truth = _truth(emu_out + emu_err)
    for rid, rows in est.items():
        assert len(rows) >= 4 * NODE1_S  # ~6 Hz odometry
        assert all(r["robot"] == rid for r in rows)
        t = np.array([r["t"] for r in rows])
        xy = np.array([[r["x"], r["y"]] for r in rows])
        assert np.all(np.diff(t) > 0)
        assert np.hypot(*(xy[-1] - xy[0])) > 0.3  # moving along the profile
        assert all(np.all(np.array(r["cov"]) > 0) for r in rows)
        # at the emulator's status times (every 5 s) the estimate is where the robot really is
        checked = [T for T in truth if t[0] <= T <= t[-1]]
        assert checked, (rid, t[0], t[-1], sorted(truth))
        for T in checked:
            k = int(np.argmin(abs(t - T)))
            assert abs(t[k] - T) < 0.2
            assert np.hypot(*(xy[k] - truth[T][rid])) < 0.25, (rid, T, xy[k], truth[T][rid])

    last1, last2 = est[1][-1], est[2][-1]
    # robot 1 saw robot 2 and completed exchanges through the link; robot 2 answered them
    assert last1["robot_observations"] >= 1
    assert last1["exchanges"] >= 1 and last1["fused"].get("robot", 0) >= 1
    assert last1["received"] >= 1 and last2["received"] >= 1 and last2["sent"] >= 1
    assert last2["received"] >= last1["exchanges"]  # a notice and a reply per exchange
    # robot 2 counts the exchanges it answered and took the reply of (none lost on this link;
    # one may still have been open when robot 1's node ended, or completed after robot 1's last
    # printed estimate)
    assert last2["exchanges"] >= 1
    assert abs(last1["exchanges"] - last2["exchanges"]) <= 1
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
