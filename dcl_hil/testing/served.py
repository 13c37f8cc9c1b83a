"""Emulated devices served in real time for a test: `emulated_rplidar`, `emulated_md49`,
`emulated_can_node`.

Each context manager builds a mock (`devices`), puts its fault schedule and two recordings around
it, opens its OS endpoints (a pty and RFC 2217 on 127.0.0.1; SLCAN on a pty for the CAN node) and
serves them from a `RealtimeLoop` in a daemon thread, the way `dcl-hil serve` does. On exit the
loop is stopped and joined and every endpoint closed, so nothing outlives the `with` block; an
exception in the service thread is raised there too.

The handle it yields is the test's side of the device: the endpoints (`.pty`, `.rfc2217`,
`.link`), faults at the device's current time (`.inject(kind, duration=None, **params)`,
`.clear()`), `.fault_log`, `.stats()`, and the ground truth: `.sent` (what the device put out,
with device times: `.sent.chunks()`, `.sent.data()`), `.wire` (what the line carried), plus what
each device knows (the lidar's `room`, the wheels' `counts()` and `distance()`). Every call takes
the lock the service loop takes, so it sees the device between two services, never in the middle
of one. Device time is seconds since serving started, the clock a schedule's `at` counts from.
"""

from __future__ import annotations

import abc
import contextlib
import os
import threading
from collections.abc import Iterator
from typing import Any

from dcl_hil.emulator.serial_endpoint import RealtimeLoop, SerialEndpoint
from dcl_hil.testing import devices
from dcl_hil.testing.recording import Recording, frame_entry
from firmware_mocks.analytic_sources import AnalyticWheels
from firmware_mocks.faults import Fault, FaultLog

LIDAR_PERIOD = 0.001  # s between services (the pacing resolution; `dcl-hil serve lidar`'s)
ENCODER_PERIOD = 0.0005  # `dcl-hil serve encoders`'s


class Handle(abc.ABC):
    """What every served device offers (see the module docstring)."""

    def __init__(self, faults: Any, endpoints: dict[str, str], link: str | None) -> None:
        self.faults = faults  # the fault layer (`FaultySerial` or the CAN node's)
        self.endpoints = dict(endpoints)
        self.link = link
        self.lock = threading.RLock()
        self._t = 0.0

    @property
    def pty(self) -> str | None:
        """The pty path a C or pyserial client opens (SLCAN for the CAN node)."""
        return self.endpoints.get("pty") or self.endpoints.get("slcan")

    @property
    def rfc2217(self) -> str | None:
        """`rfc2217://127.0.0.1:PORT` for pyserial clients with DTR and baud rate (not CAN)."""
        return self.endpoints.get("rfc2217")

    def now(self) -> float:
        """The device's current time: that of its latest service."""
        with self.lock:
            return self._t

    def inject(self, kind: str, duration: float | None = None, **params: Any) -> Fault:
        """Start a fault now (checked like a schedule entry; `duration` None: until `clear`)."""
        with self.lock:
            return self.faults.inject(kind, self._t, duration, **params)

    def clear(self) -> None:
        """End every fault in progress now."""
        with self.lock:
            self.faults.clear(self._t)

    @property
    def fault_log(self) -> list[dict[str, Any]]:
        """One entry per fault start and end (`t` in device seconds), as `--fault-log` writes."""
        with self.lock:
            return list(self.faults.fault_log)

    def stats(self) -> dict[str, int]:
        """The fault layer's counters and the endpoint's."""
        with self.lock:
            return {**self.faults.stats(), **self._endpoint_stats()}

    @abc.abstractmethod
    def _endpoint_stats(self) -> dict[str, int]: ...

    @abc.abstractmethod
    def _serve(self, now: float) -> None: ...

    def service(self, now: float) -> None:
        """One service of the loop at `now` (under the lock)."""
        with self.lock:
            self._t = now
            self._serve(now)


class _SerialHandle(Handle):
    def __init__(self, chain: devices.SerialChain, endpoint: SerialEndpoint, link: str | None):
        super().__init__(chain.faults, endpoint.endpoints, link)
        self.endpoint = endpoint
        self.device = chain.mock
        self.sent = chain.sent
        self.wire = chain.wire

    def _endpoint_stats(self) -> dict[str, int]:
        return self.endpoint.stats()

    def _serve(self, now: float) -> None:
        self.endpoint.service(now)


class LidarHandle(_SerialHandle):
    """A served RPLIDAR A2: `device` (the `RplidarA2` mock) sees `room` (true distances:
    `room.distance(world_bearings)`), `sent` holds every reply and record it put out."""

    def __init__(self, chain: devices.SerialChain, endpoint: SerialEndpoint, link: str | None):
        super().__init__(chain, endpoint, link)
        self.room = chain.mock.source


class _WheelTruth:
    """Ground truth of an encoder device: where the wheels really are."""

    wheels: AnalyticWheels
    lock: threading.RLock
    _t: float

    def distance(self) -> tuple[float, float]:
        """(left, right) rim distance [m] the wheels have rolled since serving started."""
        with self.lock:
            left, right = self.wheels.wheel_angles(self._t)
        r = devices.WHEEL_DIAMETER / 2
        return left * r, right * r


class Md49Handle(_WheelTruth, _SerialHandle):
    """A served MD49 board (`device`) on `wheels`, which follow its commands once a host sends
    SET SPEED."""

    def __init__(
        self,
        chain: devices.SerialChain,
        endpoint: SerialEndpoint,
        link: str | None,
        wheels: AnalyticWheels,
    ) -> None:
        super().__init__(chain, endpoint, link)
        self.wheels = wheels
        self._follow = devices.follow_commands(chain.mock, wheels)  # type: ignore[arg-type]

    def counts(self) -> tuple[int, int]:
        """(encoder 1, encoder 2) as the board's registers hold them now."""
        with self.lock:
            return self.device.counts(self._t)

    def _serve(self, now: float) -> None:
        self.endpoint.service(now)
        self._follow(now)


class CanHandle(_WheelTruth, Handle):
    """A served CAN tick node (`device`) behind an SLCAN adapter pty (`.pty`, `.slcan`);
    `sent` holds the frames it queued, `bus` those that reached the bus (faults applied)."""

    def __init__(
        self,
        node: Any,
        faults: Any,
        sent: Recording,
        bus: Recording,
        adapter: Any,
        link: str | None,
    ) -> None:
        super().__init__(faults, {"slcan": adapter.path}, link)
        self.device, self.sent, self.bus, self.adapter = node, sent, bus, adapter
        self.wheels = node.wheels

    @property
    def slcan(self) -> str:
        return self.adapter.path

    def counts(self) -> tuple[int, int]:
        """(left, right) counts the node latches now."""
        with self.lock:
            return self.device.counts(self._t)

    def _endpoint_stats(self) -> dict[str, int]:
        return self.adapter.stats()

    def _serve(self, now: float) -> None:
        self.adapter.service(now)  # host frames have no listener on this bus
        for msg in self.bus.transmit(now):
            self.adapter.deliver(msg)


@contextlib.contextmanager
def _running(handle: Handle, period: float) -> Iterator[None]:
    """Serve `handle` in a daemon thread until the block ends; then stop and join it."""
    loop = RealtimeLoop(period)
    failure: list[BaseException] = []

    def service(now: float) -> None:
        try:
            handle.service(now)
        except BaseException as exc:
            failure.append(exc)
            loop.stop()

    loop.add(service)
    thread = threading.Thread(target=loop.run, name=f"dcl_hil.testing {handle!r}", daemon=True)
    try:
        thread.start()
        yield
    finally:
        loop.stop()
        if thread.is_alive():
            thread.join()
    if failure:
        raise RuntimeError(f"the emulated device's service failed: {failure[0]!r}") from failure[0]


def _open_log(fault_log: str | os.PathLike[str] | None, stack: contextlib.ExitStack) -> FaultLog:
    log = FaultLog(fault_log)
    stack.callback(log.close)
    return log


def _path(link: str | os.PathLike[str] | None) -> str | None:
    return None if link is None else os.fspath(link)


def _endpoint(device: Any, pty: bool, rfc2217: bool, link: Any) -> SerialEndpoint:
    options = {} if link is None else {"link": link}  # a stable symlink to the pty, like socat
    return SerialEndpoint(device, pty=pty, rfc2217_port=0 if rfc2217 else None, **options)


@contextlib.contextmanager
def emulated_rplidar(
    room: str | tuple[float, float] = "6x4",
    pose: str | tuple[float, float, float] | None = None,
    profile: str = "a2m8",
    seed: int = 0,
    faults: devices.Faults = (),
    *,
    fault_log: str | os.PathLike[str] | None = None,
    rfc2217: bool = True,
    pty: bool = True,
    link: str | os.PathLike[str] | None = None,
    period: float = LIDAR_PERIOD,
    **mock_options: Any,
) -> Iterator[LidarHandle]:
    """An RPLIDAR A2M8 in an analytic `room` (W x H m; sensor at `pose` x, y, θ, default the
    centre), firmware `profile` (a2m8 | a2m8-legacy), served until the block ends.

    `faults`: a YAML schedule path or a list of entries (dicts as in the file, `device` optional,
    or `Fault`s); `fault_log`: also write the log as JSON lines; `link`: keep a symlink to the pty
    there; `mock_options` go to `RplidarA2` (e.g. `boot_time=0.1`)."""
    mock = devices.rplidar(room, pose, profile, seed, **mock_options)
    with contextlib.ExitStack() as stack:
        log = _open_log(fault_log, stack)
        chain = devices.SerialChain.of(mock, "lidar", faults, seed=seed, log=log)
        endpoint = stack.enter_context(_endpoint(chain.wire, pty, rfc2217, link))
        handle = LidarHandle(chain, endpoint, _path(link))
        stack.enter_context(_running(handle, period))
        yield handle


@contextlib.contextmanager
def emulated_md49(
    speed: str | tuple[float, float] = (0.0, 0.0),
    baudrate: int = 38400,
    seed: int = 0,
    faults: devices.Faults = (),
    *,
    wheels: AnalyticWheels | None = None,
    fault_log: str | os.PathLike[str] | None = None,
    rfc2217: bool = True,
    pty: bool = True,
    link: str | os.PathLike[str] | None = None,
    period: float = ENCODER_PERIOD,
    **board_options: Any,
) -> Iterator[Md49Handle]:
    """An MD49 board whose wheels' rims turn at `speed` (left, right m/s; or your own `wheels`)
    until a host sends SET SPEED, then as the board drives them; `baudrate` is its jumper.
    `faults`, `fault_log`, `link` as for `emulated_rplidar`; `board_options` go to `MD49Board`."""
    wheels = devices.wheels_of(speed) if wheels is None else wheels
    board = devices.md49(wheels, baudrate, **board_options)
    with contextlib.ExitStack() as stack:
        log = _open_log(fault_log, stack)
        chain = devices.SerialChain.of(board, "md49", faults, seed=seed, log=log)
        endpoint = stack.enter_context(_endpoint(chain.wire, pty, rfc2217, link))
        handle = Md49Handle(chain, endpoint, _path(link), wheels)
        stack.enter_context(_running(handle, period))
        yield handle


@contextlib.contextmanager
def emulated_can_node(
    speed: str | tuple[float, float] = (0.0, 0.0),
    seed: int = 0,
    faults: devices.Faults = (),
    *,
    wheels: AnalyticWheels | None = None,
    bitrate: int = 500_000,
    fault_log: str | os.PathLike[str] | None = None,
    link: str | os.PathLike[str] | None = None,
    period: float = ENCODER_PERIOD,
    **node_options: Any,
) -> Iterator[CanHandle]:
    """The CAN wheel-tick node on wheels turning at `speed` (left, right m/s), behind an SLCAN
    adapter on a pty (python-can: `can.Bus(interface="slcan", channel=handle.pty, bitrate=...,
    sleep_after_open=0)`). `faults`, `fault_log`, `link` as for `emulated_rplidar`."""
    from firmware_mocks.can_encoder_node import CanEncoderNode
    from firmware_mocks.faults.can import FaultyCanNode  # the CAN fault layer
    from firmware_mocks.slcan_adapter import SlcanAdapter

    wheels = devices.wheels_of(speed) if wheels is None else wheels
    node = CanEncoderNode(wheels, seed=seed, **node_options)
    schedule = devices.schedule_of(faults, "can")
    with contextlib.ExitStack() as stack:
        log = _open_log(fault_log, stack)
        sent = Recording(node, entry=frame_entry)
        faulty = FaultyCanNode(sent, schedule, seed=seed, log=log)
        bus = Recording(faulty, entry=frame_entry)
        options = {} if link is None else {"link": link}
        adapter = stack.enter_context(SlcanAdapter(bus_bitrate=bitrate, **options))
        handle = CanHandle(node, faulty, sent, bus, adapter, _path(link))
        stack.enter_context(_running(handle, period))
        yield handle
