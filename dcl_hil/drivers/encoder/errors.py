"""Errors of the wheel-encoder drivers (MD49 serial board, CAN wheel-tick node).

DeviceError (dcl_hil.errors)
└── EncoderError            an encoder source misbehaves
    ├── EncoderTimeout      no (complete) reply or frame in time: check power, port, baud/bitrate
    └── EncoderDisconnected the port or bus is gone and reopening failed
"""

from __future__ import annotations

from dcl_hil.errors import DeviceError


class EncoderError(DeviceError):
    """An encoder source did not behave; the message says what to check."""


class EncoderTimeout(EncoderError, TimeoutError):
    """No complete reply (MD49) or frame (CAN) arrived within the timeout."""


class EncoderDisconnected(EncoderError):
    """The serial port or CAN bus went away and could not be reopened."""
