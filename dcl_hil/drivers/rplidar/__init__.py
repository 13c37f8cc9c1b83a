"""Slamtec RPLIDAR A2: sans-I/O protocol core (`protocol`), errors, and the pyserial driver."""

from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.drivers.rplidar.errors import (
    DeviceHealthError,
    DeviceProtocolError,
    DeviceTimeout,
    LocalProtocolError,
    NoValidData,
    PortLost,
    RplidarError,
)
from dcl_hil.drivers.rplidar.protocol import Decoder, ScanAssembler, ScanMode, decode_express

__all__ = [
    "Decoder",
    "DeviceHealthError",
    "DeviceProtocolError",
    "DeviceTimeout",
    "LocalProtocolError",
    "NoValidData",
    "PortLost",
    "RPLidar",
    "RplidarError",
    "ScanAssembler",
    "ScanMode",
    "decode_express",
]
