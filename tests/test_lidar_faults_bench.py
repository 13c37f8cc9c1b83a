"""Faults on the lockstep bench: a schedule (`faults=`) and `Bench.inject` at `bench.now` reach the
served devices through the same `FaultySerial` as in real time, deterministically per seed."""

from __future__ import annotations

import pytest

from dcl_hil.drivers.rplidar import DeviceHealthError
from dcl_hil.drivers.rplidar import protocol as P
from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.emulator.bench import Bench
from dcl_hil.scenario import load_scenario
from firmware_mocks.faults import parse_schedule
from firmware_mocks.rplidar_a2 import STALL_ERROR_CODE
from tests.test_emulator_world import quiet_lidar

SCENARIO = quiet_lidar(load_scenario("bench-static"))


def corrupted_scans(seed: int) -> tuple[list, dict]:
    schedule = parse_schedule(
        [{"at": 1.0, "duration": 1.0, "device": "lidar", "robot": "robot1", "kind": "corrupt"}],
        robots=["robot1", "robot2"],
    )
    with Bench(SCENARIO, 0, seed=seed, faults=schedule) as bench:
        lidar = RPLidar(bench.ports["robot1"]["lidar"], clock=lambda: bench.now)
        lidar.start_scan("Sensitivity")
        out = []
        while bench.now < 2.5:
            bench.step()
            out += [(s.stamp, s.rejected_bytes, s.range.tobytes()) for s in lidar.poll()]
        return out, bench.devices["robot1"].lidar.stats()


def test_a_schedule_on_the_bench_is_deterministic_per_seed():
    a, stats_a = corrupted_scans(seed=3)
    b, stats_b = corrupted_scans(seed=3)
    c, _ = corrupted_scans(seed=4)
    assert a == b and stats_a == stats_b
    assert stats_a["corrupted_bytes"] > 50 and sum(r for _, r, _ in a) > 0
    assert c != a  # another seed, other bytes hit
    assert all(r == 0 for t, r, _ in a if t < 1.0)  # nothing before the schedule says


def test_inject_a_motor_stall_at_bench_now_then_reset_recovers():
    with Bench(SCENARIO, 0, seed=1) as bench:
        lidar = RPLidar(bench.ports["robot1"]["lidar"], clock=lambda: bench.now)
        lidar.start_scan("Sensitivity")
        while not lidar.poll():
            bench.step()
        t = bench.now
        fault = bench.inject("robot1", "lidar", "motor_stall", duration=2.0)
        assert fault.at == pytest.approx(t)
        freq = []
        while bench.now < t + 1.5:  # the rotor stops after ≈ 1.15 s (the spin model)
            bench.step()
            freq += [s.frequency_hz for s in lidar.poll()]
        assert freq and freq == sorted(freq, reverse=True) and freq[-1] < 8.0
        with pytest.raises(DeviceHealthError) as exc:
            lidar.start_scan("Sensitivity")  # blocking calls advance the simulated clock
        assert exc.value.error_code == STALL_ERROR_CODE
        bench.run(t + 2.05)  # the jam has cleared
        lidar.recover()
        got = []
        while not got:
            bench.step()
            got = lidar.poll()
        assert len(got[0].t) > 700 and lidar.health() == P.Health(0, 0)
    log = bench.fault_log.events
    assert [(e["phase"], e["t"]) for e in log] == [
        ("start", round(t, 6)),
        ("end", round(t + 2.0, 6)),
    ]
    assert {e["robot"] for e in log} == {"robot1"}


def test_inject_names_a_device_the_robot_has():
    with Bench(SCENARIO, 0) as bench:
        with pytest.raises(ValueError, match="robot2 has no lidar"):
            bench.inject("robot2", "lidar", "stall")
        with pytest.raises(ValueError, match="has no can"):
            bench.inject("robot1", "can", "drop")
        with pytest.raises(Exception, match=r"\.kind: 'health' is not a md49 fault"):
            bench.inject("robot1", "md49", "health")
        assert bench.inject("robot1", "md49", "stall", duration=0.1).device == "md49"
