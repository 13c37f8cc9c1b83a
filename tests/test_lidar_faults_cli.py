"""`dcl-hil serve lidar` and `dcl-hil emulate` with `--faults`, `--fault-log` and `--link`: bad
input is one line and exit 2 before any port opens; a served unplug is survived through the link
by our driver; `emulate` keeps one link per device and applies entries per robot."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest
from test_rplidar_realtime import REPO

from dcl_hil.cli import main
from dcl_hil.drivers.rplidar import PortLost, RPLidar
from dcl_hil.scenario import load_scenario


def write(path, text: str):
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    ("schedule", "message"),
    [
        (None, "--faults: "),
        ("- {at: 1, kind: stall}\n", "f.yaml[0].device: None is not one of lidar, md49, can"),
        ("- {at: 1, device: md49, kind: timeout}\n", "f.yaml[0].device: 'md49': `serve lidar`"),
        ("- {at: 1, device: lidar, robot: r1, kind: stall}\n", "f.yaml[0].robot: only"),
        ("- {at: 1, device: lidar, kind: corrupt, rate: 2}\n", "f.yaml[0].rate: "),
        ("- {at: 1, device: lidar, kind: wobble}\n", "f.yaml[0].kind: 'wobble' is not a lidar"),
        ("{at: 1}\n", "f.yaml: expected a list of faults"),
    ],
)
def test_serve_lidar_bad_schedule_is_one_line_exit_2(tmp_path, capsys, schedule, message):
    path = tmp_path / "f.yaml"
    if schedule is not None:
        path.write_text(schedule)
    assert main(["serve", "lidar", "--faults", str(path), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_serve_lidar_bad_link_and_log_are_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "file").write_text("not a link")
    cases = [
        (["--link", str(tmp_path / "nowhere" / "lidar")], "--link: folder"),
        (["--link", str(tmp_path / "file")], "--link: "),
        (["--fault-log", str(tmp_path / "nowhere" / "log")], "--fault-log: cannot write"),
    ]
    for argv, message in cases:
        assert main(["serve", "lidar", "--duration", "0.1", *argv]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, (argv, err)
    assert (tmp_path / "file").read_text() == "not a link"  # never replaced


def test_emulate_entries_must_name_one_of_the_scenarios_robots(tmp_path, capsys):
    for entry, message in [
        ("{at: 1, device: lidar, kind: stall}", "[0].robot: is required here: one of robot1"),
        ("{at: 1, device: lidar, robot: robot9, kind: stall}", "[0].robot: 'robot9' is not one"),
    ]:
        path = write(tmp_path / "f.yaml", f"- {entry}\n")
        assert main(["emulate", "--faults", path, "--duration", "0.1"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err


def test_emulate_bad_link_folder_is_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "robot1-lidar").write_text("mine")
    (tmp_path / "file").write_text("")
    for folder, message in [
        (tmp_path, "robot1-lidar' exists and is not a symlink"),
        (tmp_path / "file", "--link: cannot use folder"),
        (tmp_path / "no" / "dir", "--link: cannot use folder"),
    ]:
        assert main(["emulate", "--link", str(folder), "--duration", "0.1"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    assert (tmp_path / "robot1-lidar").read_text() == "mine"


@pytest.mark.realtime
def test_served_unplug_through_the_link_with_the_fault_log(tmp_path):
    link, ports, log = tmp_path / "lidar", tmp_path / "ports.json", tmp_path / "log.jsonl"
    faults = write(tmp_path / "f.yaml", "- {at: 1.5, duration: 1.0, device: lidar, kind: unplug}\n")
    cmd = ["serve", "lidar", "--faults", faults, "--fault-log", str(log), "--link", str(link)]
    server = subprocess.Popen(
        [sys.executable, "-m", "dcl_hil", *cmd, "--ports-file", str(ports), "--duration", "6"],
        cwd=REPO,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 15
        while not ports.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        t0 = time.monotonic()  # the schedule's 0, within one poll
        urls = json.loads(ports.read_text())["lidar"]
        assert urls["link"] == str(link) and os.readlink(link) == urls["pty"]
        with RPLidar(urls["link"], clock=lambda: time.monotonic() - t0) as lidar:
            lidar.start_scan("Sensitivity")
            with pytest.raises(PortLost):
                list(lidar.iter_scans())
            assert 1.5 - 0.05 <= time.monotonic() - t0 < 1.5 + 0.3  # t0: seen by polling
            lidar.recover(wait=3.0)
            assert time.monotonic() - t0 >= 2.5 - 0.05
            scan = next(lidar.iter_scans(1))
            assert len(scan.t) > 700 and scan.stamp > 2.5
        _, err = server.communicate(timeout=10)
    finally:
        server.kill()
    assert server.returncode == 0, err
    events = [json.loads(line) for line in log.read_text().splitlines()]
    assert events == [
        {"t": 1.5, "phase": "start", "device": "lidar", "robot": None, "kind": "unplug"},
        {"t": 2.5, "phase": "end", "device": "lidar", "robot": None, "kind": "unplug"},
    ]
    stats = json.loads(err.strip().splitlines()[-1])["stats"]["lidar"]
    assert stats["unplugged"] == stats["replugged"] == 1 and stats["fault_handed_on_bytes"] > 0
    assert not link.exists()


def test_emulate_keeps_a_link_per_device_and_applies_entries_per_robot(tmp_path):
    from dcl_hil.emulator.realtime import RealtimeBench
    from firmware_mocks.faults import parse_schedule

    scenario = load_scenario("paper-experiment")  # robot1 carries the lidar
    schedule = parse_schedule(
        [
            {"at": 0.5, "duration": 0.5, "device": "lidar", "robot": "robot1", "kind": "unplug"},
            {"at": 0.2, "device": "md49", "robot": "robot2", "kind": "drop", "rate": 0.5},
        ],
        robots=["robot1", "robot2"],
    )
    bench = RealtimeBench(scenario, faults=schedule, link_dir=tmp_path)
    try:
        ports = bench.ports()
        links = {
            f"{robot}-{device}": urls
            for robot, devices in ports.items()
            for device, urls in devices.items()
        }
        assert sorted(links) == ["robot1-lidar", "robot1-md49", "robot2-md49"]
        for name, urls in links.items():
            assert urls["link"] == str(tmp_path / name)
            assert os.readlink(tmp_path / name) == urls["pty"]
        lidar = tmp_path / "robot1-lidar"
        for now in (0.1, 0.6):
            bench.service(now)
        assert not lidar.exists() and (tmp_path / "robot1-md49").exists()
        bench.service(1.1)
        assert os.readlink(lidar) == bench.endpoints["robot1"]["lidar"].endpoints["pty"]
        stats = bench.stats()
        assert stats["robot1"]["lidar"]["unplugged"] == 1
        assert stats["robot1"]["md49"]["unplugged"] == 0
        events = [(e["t"], e["robot"], e["device"], e["phase"]) for e in bench.fault_log.events]
        assert sorted(events) == [
            (0.2, "robot2", "md49", "start"),
            (0.5, "robot1", "lidar", "start"),
            (1.0, "robot1", "lidar", "end"),
        ]
    finally:
        bench.close()
    assert list(tmp_path.iterdir()) == []
