"""The pytest plugin (entry point `pytest11: dcl_hil`): emulated devices as fixtures.

    @pytest.mark.rplidar_a2(room="8x5", seed=3, faults=[{"at": 1, "duration": 1, "kind": "stall"}])
    def test_my_driver(rplidar_a2):
        port = serial.serial_for_url(rplidar_a2.rfc2217, baudrate=115200, timeout=1)
        rplidar_a2.inject("corrupt", duration=0.5, rate=0.01)

Fixtures `rplidar_a2`, `md49_board`, `can_encoder_node` yield the handles of
`emulated_rplidar`, `emulated_md49`, `emulated_can_node` (served for the test, stopped after
it). Their options come from a marker of the same name and, over that, from indirect
parametrization (`@pytest.mark.parametrize("rplidar_a2", [{"profile": "a2m8-legacy"}],
indirect=True)`). `serial_urls` lets code that calls `serial.Serial(name)` (the `rplidar` and
`pyrplidar` packages) open `hil://` and `rfc2217://` URLs.

Loaded in every pytest run of an environment where dcl_hil is installed, so importing it only
registers the `hil://` URL and the markers; the kit is imported when a test asks for a device.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from dcl_hil.testing.register import register_url_handler

register_url_handler()

MARKERS = {
    "rplidar_a2": "emulated_rplidar",
    "md49_board": "emulated_md49",
    "can_encoder_node": "emulated_can_node",
}


def pytest_configure(config: pytest.Config) -> None:
    for fixture, factory in MARKERS.items():
        config.addinivalue_line(
            "markers",
            f"{fixture}(**options): options of the `{fixture}` fixture "
            f"(the keyword arguments of dcl_hil.testing.{factory})",
        )


def options(request: pytest.FixtureRequest, fixture: str) -> dict[str, Any]:
    """The fixture's options: its marker's keywords, then an indirect parameter's (a dict)."""
    out: dict[str, Any] = {}
    marker = request.node.get_closest_marker(fixture)
    if marker is not None:
        if marker.args:
            raise pytest.UsageError(
                f"@pytest.mark.{fixture} takes keyword options only, got {marker.args!r}"
            )
        out.update(marker.kwargs)
    param = getattr(request, "param", None)
    if param is not None:
        if not isinstance(param, dict):
            raise pytest.UsageError(
                f"indirect parameters of {fixture} are dicts of options, got {param!r}"
            )
        out.update(param)
    return out


def _served(request: pytest.FixtureRequest, fixture: str) -> Iterator[Any]:
    from dcl_hil.testing import served

    with getattr(served, MARKERS[fixture])(**options(request, fixture)) as handle:
        yield handle


@pytest.fixture
def rplidar_a2(request: pytest.FixtureRequest) -> Iterator[Any]:
    """An RPLIDAR A2M8 served on a pty and RFC 2217 (`dcl_hil.testing.LidarHandle`)."""
    yield from _served(request, "rplidar_a2")


@pytest.fixture
def md49_board(request: pytest.FixtureRequest) -> Iterator[Any]:
    """An MD49 board served on a pty and RFC 2217 (`dcl_hil.testing.Md49Handle`)."""
    yield from _served(request, "md49_board")


@pytest.fixture
def can_encoder_node(request: pytest.FixtureRequest) -> Iterator[Any]:
    """The CAN wheel-tick node behind an SLCAN pty (`dcl_hil.testing.CanHandle`)."""
    yield from _served(request, "can_encoder_node")


@pytest.fixture
def serial_urls() -> Iterator[None]:
    """`serial.Serial(name, …)` opens pyserial URLs (`hil://`, `rfc2217://`) during the test."""
    from dcl_hil.testing.serial_urls import serial_accepts_urls

    with serial_accepts_urls():
        yield
