"""Make pyserial find `hil://` (its `protocol_handler_packages` list); cheap and idempotent, so the
pytest plugin can call it in every run without importing the test kit itself."""

from __future__ import annotations

import serial

HANDLERS = "dcl_hil.testing.urlhandler"


def register_url_handler() -> None:
    if HANDLERS not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(HANDLERS)
