"""Lockstep real-time factor of the emulator: physics and rays only vs the whole bench.

Both sides run the default scenario (`paper-experiment`, trial 0) and are timed over the same
simulated seconds after a 2 s warm-up (lidar spin-up), so they cast the same rays:

- `bench_rtf_physics_only`: the PyBullet world stepping at 240 Hz with both robots driven at the
  profile's wheel speeds and robot 1's lidar rays cast at the Sensitivity mode's sample rate
  (7874 samples/s, 10 Hz), through the same `LidarSource` (noise included), on the bench's lidar
  schedule: every `Bench.lidar_every` steps (`LIDAR_SERVICE_HZ`, 60 Hz), all samples due since the
  last service in one call — the batches the RPLIDAR mock hands its source on the full side;
- `bench_rtf_full`: the `Bench` with every firmware mock producing bytes on its timed wires: the
  RPLIDAR mock streaming a Sensitivity scan (started by `RPLidar.start_scan`), both MD49 boards
  driven by the autopilot and answering GET ENCODERS at 6 Hz; the host side only drains the
  wires, at the lidar service rate (decoding is the drivers' cost, measured with the nodes in
  `e2e_rtf_over_physics_only`).

Runs alternate in pairs; the figures are medians (of the pairs' ratio for the ratio), so a noisy
shared machine slows both sides alike.
"""

from __future__ import annotations

import math
import time

import numpy as np

from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.emulator.bench import LIDAR_SERVICE_HZ, Bench
from dcl_hil.emulator.sources import LidarSource
from dcl_hil.emulator.world import World
from dcl_hil.scenario import load_scenario

SIM_SECONDS = 6.0
WARMUP = 2.0  # simulated seconds before timing: the lidar motor spins up, the scan starts
REPEATS = 5
SAMPLE_RATE = 1e6 / 127.0  # Sensitivity: 127 µs per sample
SCAN_HZ = 10.0
GET_ENCODERS = b"\x00\x25"


def physics_only(seconds: float, trial_index: int = 0) -> float:
    s = load_scenario()
    trial = s.trial(trial_index)
    world = World(s, trial)
    lidar = LidarSource(world, "robot1", s.lidar, np.random.default_rng(0))
    k_sample = int(WARMUP * SAMPLE_RATE)
    every = max(1, round(1.0 / (LIDAR_SERVICE_HZ * world.dt)))  # as `Bench.lidar_every`
    started = 0.0
    while world.now < WARMUP + seconds - 1e-9:
        if not started and world.now >= WARMUP - 1e-9:
            started = time.perf_counter()
        for r in s.robots:
            v, w = trial.command(r.name, world.now)
            half = 0.5 * w * r.wheels.track
            radius = r.wheels.diameter / 2
            world.robots[r.name].set_wheel_speeds((v - half) / radius, (v + half) / radius)
        world.step()
        if world.now > WARMUP and world.steps % every == 0:
            k_end = int(world.now * SAMPLE_RATE)  # the samples due since the last service
            t = np.arange(k_sample, k_end) / SAMPLE_RATE
            k_sample = k_end
            lidar.ranges(t, (2 * math.pi * SCAN_HZ * t) % (2 * math.pi))
    elapsed = time.perf_counter() - started
    world.close()
    return seconds / elapsed


def full(seconds: float) -> float:
    with Bench(load_scenario(), 0) as bench:
        RPLidar(bench.ports["robot1"]["lidar"], clock=lambda: bench.now).start_scan("Sensitivity")
        lidar = bench.ports["robot1"]["lidar"]
        boards = [bench.ports[n]["md49"] for n in ("robot1", "robot2")]
        for port in (lidar, *boards):
            port.timeout = 0
        next_poll, received, started = 0.0, 0, 0.0
        while bench.now < WARMUP + seconds - 1e-9:
            if not started and bench.now >= WARMUP - 1e-9:
                started, received = time.perf_counter(), 0
            bench.step()
            if bench.now >= next_poll:
                for port in boards:
                    port.write(GET_ENCODERS)
                next_poll += 1 / 6
            if bench.world.steps % bench.lidar_every == 0:  # drain as often as bytes move
                for port in (lidar, *boards):
                    received += len(port.read(1 << 16))
        elapsed = time.perf_counter() - started
        expected = 0.95 * 132 * SAMPLE_RATE / 96 * seconds  # ultra capsules at full rate
        if received < expected:
            raise RuntimeError(f"full bench delivered {received} bytes, expected > {expected:.0f}")
        return seconds / elapsed


def run() -> dict[str, float]:
    phys, whole = [], []
    for _ in range(REPEATS):  # alternate, so drifts in machine load hit both sides
        phys.append(physics_only(SIM_SECONDS))
        whole.append(full(SIM_SECONDS))
    ratios = np.array(whole) / np.array(phys)
    return {
        "bench_rtf_physics_only": float(np.median(phys)),
        "bench_rtf_full": float(np.median(whole)),
        "bench_rtf_full_over_physics_only": float(np.median(ratios)),
    }


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key:40s} {value:10.3f}")
