"""EMG49 wheel encoders: the MD49 serial board and the CAN wheel-tick node, plus odometry.

- `md49_protocol`: sans-I/O MD49 codec (command table, reply lengths, board and host parsers).
- `md49.MD49`: host driver over any pyserial URL or open port object.
- `can_codec`: WHEEL_TICKS / WHEEL_STATUS through cantools and the shipped `wheel_ticks.dbc`.
- `can.CanWheelEncoder`: host driver over any python-can bus.
- `emg49`: geometry, modular deltas, `Odometer` (exact-arc integration).
"""

from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.emg49 import DISCONTINUITY, Emg49Geometry, Odometer, count_delta
from dcl_hil.drivers.encoder.errors import EncoderDisconnected, EncoderError, EncoderTimeout
from dcl_hil.drivers.encoder.md49 import MD49

__all__ = [
    "DISCONTINUITY",
    "MD49",
    "CanWheelEncoder",
    "Emg49Geometry",
    "EncoderDisconnected",
    "EncoderError",
    "EncoderTimeout",
    "Odometer",
    "count_delta",
]
