"""Errors of the RPLIDAR driver and codec.

    DeviceError (dcl_hil.errors)
    └── RplidarError                 anything this package raises on purpose
        ├── LocalProtocolError       we misused the codec (bad PWM, payload on a payload-less cmd)
        ├── DeviceProtocolError      the device answered something that does not fit the request
        ├── DeviceTimeout            no (complete) answer in time; also a TimeoutError
        │   └── NoValidData          bytes keep coming but none decode (carries what it saw)
        ├── DeviceHealthError        the device reports Warning/Error health; carries the code
        └── PortLost                 the port failed under an open handle (USB unplugged)

Messages say what to check: the port, the baud rate (115200 for an A2M8), power/USB cable, the
motor, or the health code.
"""

from __future__ import annotations

from dcl_hil.errors import DeviceError


class RplidarError(DeviceError):
    """Base of every deliberate RPLIDAR error."""


class LocalProtocolError(RplidarError, ValueError):
    """The caller asked the codec for something the protocol cannot express."""


class DeviceProtocolError(RplidarError):
    """The device sent a well-framed answer that does not fit what was asked."""


class DeviceTimeout(RplidarError, TimeoutError):
    """The device did not answer (completely) in time."""


class NoValidData(DeviceTimeout):
    """Bytes arrive but none decode: the wrong baud rate, another device, or line noise.

    `bytes_received` counts the bytes read in that time, `rejected` the decoder's rejections by
    reason since the last valid record.
    """

    def __init__(self, message: str, bytes_received: int, rejected: dict[str, int]) -> None:
        super().__init__(message)
        self.bytes_received = bytes_received
        self.rejected = rejected


class DeviceHealthError(RplidarError):
    """The device reports a health problem (status 1 Warning, 2 Error = Protection Stop)."""

    def __init__(self, status: int, error_code: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.error_code = error_code


class PortLost(RplidarError, ConnectionError):
    """The port failed under an open handle: the USB adapter was unplugged, the pty or the
    RFC 2217 server went away. `RPLidar.recover()` reopens a port the driver opened itself."""
