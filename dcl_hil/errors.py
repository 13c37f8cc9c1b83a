"""The root of every error dcl_hil raises on purpose.

    DclHilError                 anything dcl_hil raises deliberately (CLI: one line, exit 1)
    ├── ConfigError             the user's scenario file or command line is wrong (CLI: exit 2)
    └── DeviceError             a device (real or emulated) misbehaves; subpackages refine it
                                (e.g. drivers.rplidar.errors, drivers.encoder.errors)

Messages name the field or port, quote the offending value with !r, and say what to check.
"""

from __future__ import annotations


class DclHilError(Exception):
    """Base of every deliberate dcl_hil error."""


class ConfigError(DclHilError, ValueError):
    """Bad configuration: names the field, the value and what is allowed."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


class DeviceError(DclHilError):
    """A device did not behave: subclasses say which and what to check."""
