"""`serial_accepts_urls()`: let code that opens ports with `serial.Serial(name, …)` open URLs.

Many drivers (the `rplidar` and `pyrplidar` packages among them) call `serial.Serial(port, …)`,
which takes device paths only. Inside this context `serial.Serial` opens a name with `://` through
`serial.serial_for_url` (so `hil://`, `rfc2217://`, `socket://` work) and anything else as before.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import serial


@contextlib.contextmanager
def serial_accepts_urls() -> Iterator[None]:
    """`serial.Serial` accepts pyserial URLs until the context ends (not thread-local)."""
    native = serial.Serial

    def open_port(port: Any = None, *args: Any, **kwargs: Any) -> Any:
        if isinstance(port, str) and "://" in port:
            return serial.serial_for_url(port, *args, **kwargs)
        return native(port, *args, **kwargs)

    serial.Serial = open_port  # type: ignore[misc,assignment]
    try:
        yield
    finally:
        serial.Serial = native  # type: ignore[misc]
