"""How the whole byte path's cost grows with the team: N = 10 against N = 2 in one run.

Each side is one trial of the `team` scenario, shortened to `STEPS` estimator steps, through
`run_trial` in this process (`parallel=False`, so process CPU is the whole cost): the world with
every robot's RPLIDAR, MD49 and CAN mocks, the timed wires, every robot's drivers, front end,
association and observer filter, then all seven methods (CCL as deployed, DCL over the link).

- `team_cpu_per_robot_growth_10_over_2`: CPU seconds per simulated second per robot at N = 10 over
  N = 2 (1.0 = cost linear in the team; each robot's lidar sees more robots and landmarks in a
  larger room, and CCL's joint state grows as 3N);
- `team_bench_rtf_10_robots`: simulated seconds per wall second of the N = 10 trial (absolute:
  depends on this machine and its load);
- `dcl_bytes_per_robot_s_growth_10_over_2`: DCL link bytes per robot per simulated second, N = 10
  over N = 2 (DCL talks on every relative measurement; a robot in the middle of a larger grid has
  more neighbours in sight).
"""

from __future__ import annotations

import dataclasses
import os
import time

from dcl_hil.estimator import METHODS
from dcl_hil.experiment.pipeline import run_trial
from dcl_hil.link import LinkConfig
from dcl_hil.scenario import load_scenario

STEPS = 36  # 6 s of simulated time per side


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def team_trial(robots: int, steps: int = STEPS) -> dict[str, float]:
    """CPU and wall seconds per simulated second, and DCL bytes per robot per second."""
    s = load_scenario("team", robots=robots)
    s = dataclasses.replace(s, protocol=dataclasses.replace(s.protocol, steps=steps))
    link = LinkConfig.from_scenario(s.link)
    cpu, wall = _cpu(), time.perf_counter()
    result = run_trial(s, 0, list(METHODS), link, parallel=False)
    cpu, wall = _cpu() - cpu, time.perf_counter() - wall
    duration = s.protocol.duration
    return {
        "cpu_per_s": cpu / duration,
        "rtf": duration / wall,
        "dcl_bytes_per_robot_s": result.runs["DCL"].comm.get("bytes", 0) / robots / duration,
    }


def run() -> dict[str, float]:
    small, large = team_trial(2), team_trial(10)
    return {
        "team_cpu_per_robot_growth_10_over_2": (large["cpu_per_s"] / 10) / (small["cpu_per_s"] / 2),
        "team_bench_rtf_10_robots": large["rtf"],
        "team_bench_rtf_2_robots": small["rtf"],
        "team_cpu_per_robot_s_2_robots": small["cpu_per_s"] / 2,
        "team_cpu_per_robot_s_10_robots": large["cpu_per_s"] / 10,
        "dcl_bytes_per_robot_s_growth_10_over_2": large["dcl_bytes_per_robot_s"]
        / small["dcl_bytes_per_robot_s"],
        "dcl_bytes_per_robot_s_2_robots": small["dcl_bytes_per_robot_s"],
        "dcl_bytes_per_robot_s_10_robots": large["dcl_bytes_per_robot_s"],
    }
