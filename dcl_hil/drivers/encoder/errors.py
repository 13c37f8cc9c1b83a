"""Errors of the wheel-encoder drivers (MD49 serial board, CAN wheel-tick node).

DeviceError (dcl_hil.errors)
└── EncoderError            an encoder source misbehaves
    ├── EncoderUsageError   the codec was asked for what the protocol cannot express (a speed
    │                       outside the mode or not finite, a data byte on a data-less command);
    │                       also a ValueError
    ├── MalformedFrame      a CAN frame with one of our IDs whose payload does not fit the DBC;
    │                       also a ValueError (the driver counts it, never raises it)
    ├── EncoderTimeout      no (complete) reply or frame in time: check power, port, baud/bitrate
    └── EncoderDisconnected the port or bus is gone and reopening failed
"""

from __future__ import annotations

from dcl_hil.errors import DeviceError


class EncoderError(DeviceError):
    """An encoder source did not behave; the message says what to check."""


class EncoderUsageError(EncoderError, ValueError):
    """The caller asked the codec for a command or value the protocol cannot carry."""


class MalformedFrame(EncoderError, ValueError):
    """A frame with a WHEEL_TICKS / WHEEL_STATUS ID whose payload cannot be decoded."""


class EncoderTimeout(EncoderError, TimeoutError):
    """No complete reply (MD49) or frame (CAN) arrived within the timeout."""


class EncoderDisconnected(EncoderError):
    """The serial port or CAN bus went away and could not be reopened."""
