"""The pytest plugin: fixtures configured by markers and indirect parameters, its markers known to
`--strict-markers`, nothing heavy imported until a test asks for a device, and the examples file
(a user's suite outside tests/) run as a user runs it."""

from __future__ import annotations

import importlib
import inspect
import os
import pathlib
import re
import subprocess
import sys

import pytest

import dcl_hil.testing.served  # noqa: F401  (pytester's in-process runs must not import numpy anew)
from dcl_hil.emulator.serial_endpoint import SerialEndpoint
from firmware_mocks.rplidar_a2 import RplidarA2

pytest_plugins = ["pytester"]
REPO = pathlib.Path(__file__).resolve().parents[1]
# the plugin by module name, whether or not an installed dcl_hil also registers it as `dcl_hil`
PLUGIN = ("-p", "no:dcl_hil", "-p", "dcl_hil.testing.plugin")


def env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO))


def test_the_entry_point_names_the_plugin():
    text = (REPO / "pyproject.toml").read_text()  # (tomllib is 3.11+; the project takes 3.10)
    section = text.split("[project.entry-points.pytest11]\n", 1)[1].split("\n[", 1)[0]
    target = re.search(r'^dcl_hil = "([\w.]+)"$', section, re.M).group(1)
    plugin = importlib.import_module(target)
    assert {"rplidar_a2", "md49_board", "can_encoder_node", "serial_urls"} <= set(vars(plugin))


def test_importing_the_plugin_loads_no_emulator():
    code = (
        "import sys, dcl_hil.testing.plugin, serial\n"
        "names = ('numpy', 'firmware_mocks', 'dcl_hil.testing.served')\n"
        "heavy = [m for m in names if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "assert 'dcl_hil.testing.urlhandler' in serial.protocol_handler_packages\n"
    )
    done = subprocess.run([sys.executable, "-c", code], env=env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


@pytest.mark.realtime
def test_markers_and_indirect_parameters_configure_the_fixtures(pytester):
    """One in-process run (each costs seconds): options applied, `--strict-markers` satisfied,
    bad options reported as errors that name them."""
    pytester.makepyfile(
        """
        import pytest

        @pytest.mark.rplidar_a2(room="8x5", seed=3)
        def test_marker(rplidar_a2):
            assert (rplidar_a2.room.width, rplidar_a2.room.height) == (8.0, 5.0)
            assert rplidar_a2.pty.startswith("/dev/pts/")
            assert rplidar_a2.rfc2217.startswith("rfc2217://127.0.0.1:")

        @pytest.mark.rplidar_a2(room="8x5", profile="a2m8")
        @pytest.mark.parametrize("rplidar_a2", [{"profile": "a2m8-legacy"}], indirect=True)
        def test_param_over_marker(rplidar_a2):
            assert rplidar_a2.device.profile.info.firmware_minor == 20
            assert rplidar_a2.room.width == 8.0

        @pytest.mark.md49_board(speed=(0.2, 0.3), faults=[{"at": 0.0, "kind": "drop"}])
        def test_md49(md49_board):
            assert md49_board.wheels.rates[1] / md49_board.wheels.rates[0] == pytest.approx(1.5)
            while md49_board.now() == 0.0:
                pass
            assert md49_board.fault_log[0]["kind"] == "drop"

        @pytest.mark.can_encoder_node(speed=(0.1, 0.1))
        def test_plain(md49_board):
            assert md49_board.wheels.rates == (0.0, 0.0)

        @pytest.mark.rplidar_a2("8x5")
        def test_positional(rplidar_a2):
            pass

        @pytest.mark.rplidar_a2(room="8by5")
        def test_bad_room(rplidar_a2):
            pass

        @pytest.mark.parametrize("md49_board", ["fast"], indirect=True)
        def test_bad_param(md49_board):
            pass
        """
    )
    result = pytester.runpytest("--strict-markers", *PLUGIN)
    result.assert_outcomes(passed=4, errors=3)
    text = "\n".join(result.outlines)
    assert "keyword options only" in text and "--room: expected WxH" in text
    assert "indirect parameters of md49_board are dicts" in text


def _has_device_faults() -> bool:
    """The lidar mock's fault hooks and the endpoints' `link` (the lidarfaults branch)."""
    return (
        hasattr(RplidarA2, "fault_started")
        and "link" in inspect.signature(SerialEndpoint).parameters
    )


@pytest.mark.realtime
@pytest.mark.parametrize(
    ("example", "passed"),
    [
        ("test_my_driver.py", 6),
        pytest.param(
            "test_lidar_recovery.py",
            2,
            marks=pytest.mark.skipif(
                not _has_device_faults(), reason="needs the lidar's unplug/keep_streaming hooks"
            ),
        ),
    ],
)
def test_the_examples_pass_as_a_users_suite_runs_them(example, passed):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            f"examples/{example}",
            "-q",
            *PLUGIN,
            "-p",
            "no:cacheprovider",
        ],
        cwd=REPO,
        env=env(),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert f"{passed} passed" in done.stdout
