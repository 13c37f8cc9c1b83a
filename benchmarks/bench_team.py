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
  more neighbours in sight);
- `team_ray_us_10_robots` and `team_ray_full_bullet_over_ray_client_10_robots`: thread CPU per
  lidar ray of `World.cast` (the ray client: static mesh and target prisms) and that of the same
  rays through `World.cast_bullet` (the physics client with every robot, as before), alternating
  call by call, on every lidar of an N = 10 world while its robots drive: lidar-service-sized
  batches (1/60 s of a Sensitivity scan, 60° of a revolution).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np

from dcl_hil.emulator.world import World
from dcl_hil.estimator import METHODS
from dcl_hil.experiment.pipeline import run_trial
from dcl_hil.link import LinkConfig
from dcl_hil.scenario import load_scenario

STEPS = 36  # 6 s of simulated time per side
RAYS_PER_CALL = 131  # 7874 samples/s at the bench's 60 Hz lidar service
RAY_LENGTH = 12.5  # max_range + CAST_MARGIN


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


def ray_costs(robots: int = 10, services: int = 60) -> tuple[float, float]:
    """Thread CPU per ray [µs] of `World.cast` and of `World.cast_bullet` on the same batches."""
    s = load_scenario("team", robots=robots)
    world = World(s, s.trial(0))
    rng = np.random.default_rng(0)
    fast = full = 0.0
    n = 0
    try:
        for k in range(services):
            for body in world.robots.values():
                body.set_wheel_speeds(*rng.uniform(2.0, 4.0, 2))
            for _ in range(4):  # the bench's lidar service: every 4th step at 240 Hz
                world.step()
            for robot, body in world.robots.items():
                x, y, th = world.pose(robot)
                mount = s.robot(robot).lidar
                a = th + k * math.pi / 3 + np.linspace(0, math.pi / 3, RAYS_PER_CALL)
                o = np.tile(
                    [x + mount.x * math.cos(th), y + mount.x * math.sin(th), mount.z], (len(a), 1)
                )
                e = o + RAY_LENGTH * np.column_stack([np.cos(a), np.sin(a), np.zeros(len(a))])
                t0 = time.thread_time()
                world.cast(o, e, body.group)
                t1 = time.thread_time()
                world.cast_bullet(o, e, body.group)
                fast, full, n = fast + t1 - t0, full + time.thread_time() - t1, n + len(a)
    finally:
        world.close()
    return fast / n * 1e6, full / n * 1e6


def _ratio(a: float, b: float) -> float:
    """a / b, NaN when b is 0: since the host-start fix the N = 2 robots of the first 6 s never
    come into sight of each other, so their DCL sends nothing and the growth is undefined."""
    return a / b if b else math.nan


def run() -> dict[str, float]:
    small, large = team_trial(2), team_trial(10)
    fast, full = ray_costs()
    return {
        "team_ray_us_10_robots": fast,
        "team_ray_full_bullet_us_10_robots": full,
        "team_ray_full_bullet_over_ray_client_10_robots": full / fast,
        "team_cpu_per_robot_growth_10_over_2": (large["cpu_per_s"] / 10) / (small["cpu_per_s"] / 2),
        "team_bench_rtf_10_robots": large["rtf"],
        "team_bench_rtf_2_robots": small["rtf"],
        "team_cpu_per_robot_s_2_robots": small["cpu_per_s"] / 2,
        "team_cpu_per_robot_s_10_robots": large["cpu_per_s"] / 10,
        "dcl_bytes_per_robot_s_growth_10_over_2": _ratio(
            large["dcl_bytes_per_robot_s"], small["dcl_bytes_per_robot_s"]
        ),
        "dcl_bytes_per_robot_s_2_robots": small["dcl_bytes_per_robot_s"],
        "dcl_bytes_per_robot_s_10_robots": large["dcl_bytes_per_robot_s"],
    }
