"""One spelling for the options several commands share, and no silent waits.

Before, `dcl-hil mrclam --methods DCL,CCL` failed ("unknown method 'DCL,CCL'") while `run` and
`sweep` took that comma list, and a missing `--ports-file` waited 10 s in silence.
"""

from __future__ import annotations

import json
import threading
import time

import pytest

from dcl_hil.cli import build_parser
from dcl_hil.commands.lidar import resolve_port
from dcl_hil.commands.options import parse_methods
from dcl_hil.errors import ConfigError


@pytest.mark.parametrize(
    "argv",
    [["run"], ["sweep"], ["mrclam", "some/dir"]],
)
def test_every_command_takes_methods_as_one_comma_list(argv) -> None:
    parser = build_parser()
    args = parser.parse_args([*argv, "--methods", "dcl, CCL,DCL"])
    assert parse_methods(args.methods) == ("DCL", "CCL")
    with pytest.raises(ConfigError, match=r"^--methods: unknown \['EKF'\]"):
        parse_methods(parser.parse_args([*argv, "--methods", "DCL,EKF"]).methods)
    with pytest.raises(ConfigError, match="names no method"):
        parse_methods(" , ")


def test_mrclam_defaults_to_every_method() -> None:
    from dcl_hil.estimator import METHODS

    args = build_parser().parse_args(["mrclam", "d"])
    assert parse_methods(args.methods) == tuple(METHODS)


def _lidar_args(path, wait: float):
    return build_parser().parse_args(
        ["lidar", "info", "--ports-file", str(path), "--wait", str(wait)]
    )


def test_missing_ports_file_says_it_waits_and_for_what(tmp_path, capsys) -> None:
    path = tmp_path / "ports.json"
    started = time.monotonic()
    with pytest.raises(ConfigError, match=r"^--ports-file: .* did not appear within 0\.3 s"):
        resolve_port(_lidar_args(path, 0.3))
    assert 0.3 <= time.monotonic() - started < 3.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "waiting up to 0.3 s for the lidar endpoint" in err, err
    with pytest.raises(ConfigError, match=r"^--wait: "):
        resolve_port(_lidar_args(path, -1))


def test_ports_file_written_while_waiting_is_used(tmp_path, capsys) -> None:
    path = tmp_path / "ports.json"

    def serve() -> None:
        time.sleep(0.2)
        path.write_text("{")  # half-written: keep waiting
        time.sleep(0.2)
        path.write_text(json.dumps({"lidar": {"rfc2217": "rfc2217://127.0.0.1:5"}}))

    writer = threading.Thread(target=serve)
    writer.start()
    try:
        assert resolve_port(_lidar_args(path, 5.0)) == "rfc2217://127.0.0.1:5"
    finally:
        writer.join()
    assert "waiting up to 5 s" in capsys.readouterr().err
    capsys.readouterr()
    assert resolve_port(_lidar_args(path, 5.0)) == "rfc2217://127.0.0.1:5"  # there: no notice
    assert capsys.readouterr().err == ""
