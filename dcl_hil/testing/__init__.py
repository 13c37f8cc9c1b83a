"""dcl_hil's device test kit: emulated devices for your own driver's tests.

    from dcl_hil.testing import emulated_rplidar
    with emulated_rplidar(room="6x4", faults=[{"at": 1, "duration": 1, "kind": "stall"}]) as lidar:
        port = serial.serial_for_url(lidar.rfc2217)        # or lidar.pty, lidar.link
        lidar.inject("corrupt", duration=0.5, rate=0.01)   # at the device's current time

    serial.serial_for_url("hil://rplidar-a2?room=6x4&seed=1")   # in process, no pty

Importing this package registers the `hil://` pyserial URL (`hil_url`) and nothing more: the
rest loads on first use, so the pytest plugin (`plugin`: fixtures `rplidar_a2`, `md49_board`,
`can_encoder_node`), loaded in every pytest run, costs nothing until a test asks for a device.
docs/testing.md has examples.
"""

from __future__ import annotations

import importlib
from typing import Any

from dcl_hil.testing.register import register_url_handler

register_url_handler()

_LAZY = {
    "CanHandle": "served",
    "LidarHandle": "served",
    "Md49Handle": "served",
    "emulated_can_node": "served",
    "emulated_md49": "served",
    "emulated_rplidar": "served",
    "serial_accepts_urls": "serial_urls",
}
__all__ = [*_LAZY, "register_url_handler"]


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
