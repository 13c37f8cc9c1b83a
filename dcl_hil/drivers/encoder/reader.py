"""Open an encoder source from a user's spec and turn its samples into odometry (for the CLI).

`--md49 URL` is any pyserial URL; `--can INTERFACE:CHANNEL` is a python-can interface and channel
(`socketcan:can0`, `slcan:/dev/ttyACM0`, `virtual:test`). slcan is opened with
`sleep_after_open=0`: USB-CAN adapters (CANable, Lawicel) do not reset on open.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import can

from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.emg49 import Emg49Geometry, Odometer
from dcl_hil.drivers.encoder.errors import EncoderDisconnected
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.errors import ConfigError
from dcl_hil.samples import Odometry, WheelTicks


def parse_can_spec(spec: str) -> tuple[str, str]:
    """'INTERFACE:CHANNEL' → (interface, channel); ConfigError naming --can otherwise."""
    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise ConfigError(
            "--can", f"expected INTERFACE:CHANNEL (e.g. socketcan:can0), got {spec!r}"
        )
    return interface, channel


@contextlib.contextmanager
def open_samples(
    *,
    md49: str | None = None,
    can_spec: str | None = None,
    baudrate: int = 38400,
    bitrate: int = 500_000,
    rate_hz: float = 6.0,
    count: int | None = None,
) -> Iterator[Iterator[WheelTicks]]:
    """Context manager yielding an iterator of `count` samples (forever if None) from one source."""
    if (md49 is None) == (can_spec is None):
        raise ConfigError("--md49/--can", "give exactly one encoder source")
    if md49 is not None:
        with MD49(md49, baudrate=baudrate, rate_hz=rate_hz) as driver:  # open failures: typed
            yield driver.samples(count)
        return
    with open_can_bus(can_spec, bitrate) as bus:  # type: ignore[arg-type]
        yield CanWheelEncoder(bus, name=can_spec).samples(count)


def open_can_bus(can_spec: str, bitrate: int = 500_000) -> can.BusABC:
    """The python-can bus named by 'INTERFACE:CHANNEL' (slcan at `bitrate`, no open delay)."""
    interface, channel = parse_can_spec(can_spec)
    kwargs: dict[str, object] = {"interface": interface, "channel": channel}
    if interface == "slcan":
        kwargs |= {"bitrate": bitrate, "sleep_after_open": 0}
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise EncoderDisconnected(
            f"CAN {interface}:{channel}: cannot open the bus: {exc}; check the interface name "
            f"(socketcan, slcan, virtual), the channel and that the adapter is plugged in"
        ) from exc


def with_odometry(
    samples: Iterator[WheelTicks], geometry: Emg49Geometry
) -> Iterator[tuple[WheelTicks, Odometry | None]]:
    """Pair each sample with its odometry (None for a baseline sample)."""
    odometer = Odometer(geometry)
    for ticks in samples:
        yield ticks, odometer.update(ticks)
