"""The lockstep bench: world, firmware mocks and host-side ports on one simulated clock.

    bench = Bench(load_scenario("paper-experiment"), trial=0, seed=1)
    lidar = RPLidar(bench.ports["robot1"]["lidar"])     # any driver taking a pyserial-like port
    bench.can["robot1"]                                 # host CAN bus when encoders ride on CAN
    bench.add_host(lambda t: ...)                       # called after every bench step
    bench.inject("robot1", "lidar", "stall", duration=1.5)   # a fault now (or `faults=` schedule)
    for t in bench:                                     # physics steps until the trial ends
        ...
    track = bench.ground_truth.downsampled("robot1", 10.0)

One `SimClock` carries time. The bench is a ticker on it: whenever the clock advances — by
`Bench.step()` or by a driver's blocking `WirePort.read` waiting for bytes — the world takes every
physics step that is due (steps stay on the k·dt grid), the MD49 boards' speed targets go to the
wheel motors, the autopilots send the profile's speeds where no host drives the board, and every
device exchanges the bytes due by then over its timed wires (arrival times from the baud rate).

The lidar links are serviced `lidar_service_hz` times a second (default 60: six per 10 Hz
revolution; at least 20, once per revolution of the mock's fastest 15 Hz motor, which its offset
model needs) and whenever host bytes reach the lidar, so the RPLIDAR mock measures a few steps of
samples per call. Its bytes and their wire times do not depend on the rate (each record keeps its
ready time; `LidarSource` noise is keyed by sample), but the host sees them up to one service
period late, and the rays meet the other robot where it is at the service time (see
`dcl_hil.emulator.sources`). The MD49 links move bytes only when the host's bytes have arrived or
the board has an answer due (the same bytes at the same times as servicing them every step).

Faults: `faults=` (a schedule, `firmware_mocks.faults`; `at` counts from time 0) and
`inject(robot, device, kind, duration=None, **params)` at `bench.now`; starts and ends go to
`bench.fault_log`. The devices apply them at their exact times, so the schedule does not depend
on the service rates either (except what a host sees of it, a service period late).

Host hooks run once per `step()`, never from inside a blocking read, so a hook may itself block on
a port. Everything is deterministic for a scenario, trial and seed: the same bytes on every wire.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

import can

from dcl_hil.emulator.devices import DeviceFactory, TickNode, mock_devices
from dcl_hil.emulator.rig import EPS, Rig
from dcl_hil.emulator.world import GroundTruth
from dcl_hil.scenario import Scenario
from dcl_hil.transport.can_bus import SimCanNetwork
from dcl_hil.transport.lockstep import SerialLink
from dcl_hil.transport.wire import SimClock, WirePort
from firmware_mocks.faults import Fault, FaultLog

CAN_FRAME_BITS = 125  # an 8-byte standard frame with typical bit stuffing
LIDAR_SERVICE_HZ = 60.0  # RPLIDAR link services per second (6 per 10 Hz revolution)
MIN_LIDAR_SERVICE_HZ = 20.0  # at least once per revolution at the mock's 15 Hz top speed


class Bench:
    """The scenario's world and devices in lockstep; see the module docstring."""

    def __init__(
        self,
        scenario: Scenario,
        trial: int = 0,
        seed: int | None = None,
        *,
        devices: DeviceFactory = mock_devices,
        lidar_service_hz: float = LIDAR_SERVICE_HZ,
        faults: Sequence[Fault] = (),
        fault_log: FaultLog | None = None,
    ) -> None:
        if not lidar_service_hz >= MIN_LIDAR_SERVICE_HZ:
            raise ValueError(
                f"lidar_service_hz must be >= {MIN_LIDAR_SERVICE_HZ:g}, got {lidar_service_hz!r}"
            )
        self.rig = Rig(scenario, trial, seed, devices=devices, faults=faults, fault_log=fault_log)
        self.fault_log = self.rig.fault_log
        self.scenario, self.trial, self.seed = scenario, self.rig.trial, self.rig.seed
        self.world, self.dt = self.rig.world, self.rig.dt
        self.duration = scenario.protocol.duration
        self.clock = SimClock(step=self.dt)
        self.lidar_every = max(1, round(1.0 / (lidar_service_hz * self.dt)))  # physics steps
        self.devices, self.autopilots = self.rig.devices, self.rig.autopilots
        self.lidar_sources, self.wheel_sources = self.rig.lidar_sources, self.rig.wheel_sources
        self.links: dict[str, dict[str, SerialLink]] = {}
        self.ports: dict[str, dict[str, WirePort]] = {}
        for name, devs in self.devices.items():
            links = {"md49": SerialLink(self.autopilots[name], self.clock, f"{name}/md49")}
            if devs.lidar is not None:
                links["lidar"] = SerialLink(devs.lidar, self.clock, f"{name}/lidar")
            self.links[name] = links
            self.ports[name] = {k: link.port for k, link in links.items()}
        self._md49_links = [links["md49"] for links in self.links.values()]
        self._lidar_links = [links["lidar"] for links in self.links.values() if "lidar" in links]
        # CAN: one segment per robot, the tick node on one bus, the host's bus in `self.can`.
        self.can: dict[str, can.BusABC] = {}
        self._can_nodes: list[tuple[TickNode, can.BusABC]] = []
        for robot in scenario.robots:
            node = self.devices[robot.name].can_node
            if node is None:
                continue
            net = SimCanNetwork(
                lambda: self.clock.now, frame_time=CAN_FRAME_BITS / robot.encoders.can_bitrate
            )
            self._can_nodes.append((node, net.bus(f"{robot.name}/can-node")))
            self.can[robot.name] = net.bus(f"{robot.name}/can")
        self._hosts: list[Callable[[float], None]] = []
        self.clock.add_ticker(self._tick)

    # -- stepping ---------------------------------------------------------------------------
    @property
    def now(self) -> float:
        return self.clock.now

    @property
    def ground_truth(self) -> GroundTruth:
        return self.world.ground_truth

    def inject(
        self, robot: str, device: str, kind: str, duration: float | None = None, **params: Any
    ) -> Fault:
        """Start a fault of `kind` on `robot`'s `device` (lidar | md49 | can) at `bench.now`."""
        devs = self.devices[robot]
        target = {"lidar": devs.lidar, "md49": devs.md49, "can": devs.can_node}.get(device)
        if target is None or not hasattr(target, "inject"):
            raise ValueError(f"{robot} has no {device} that takes faults")
        return target.inject(kind, self.clock.now, duration, **params)

    def add_host(self, hook: Callable[[float], None]) -> None:
        """`hook(t)` after every `step()`, once the bytes due by t are on the wires."""
        self._hosts.append(hook)

    def step(self) -> float:
        """Advance to the next physics step; return the new time."""
        target = (self.world.steps + 1) * self.dt
        self.clock.advance(max(target - self.clock.now, 0.0))
        for hook in self._hosts:
            hook(self.clock.now)
        return self.clock.now

    def run(self, duration: float | None = None) -> float:
        """Step until `duration` seconds of simulated time (default: the trial's) have passed."""
        end = self.duration if duration is None else duration
        while self.clock.now < end - EPS:
            self.step()
        return self.clock.now

    def __iter__(self) -> Iterator[float]:
        while self.clock.now < self.duration - EPS:
            yield self.step()

    def _tick(self, now: float) -> None:
        rig = self.rig
        rig.advance(now)
        if now >= rig.next_drive:
            rig.drive(now)
            for link in self._md49_links:  # an autopilot may have fed its board
                link.refresh()
        for link in self._md49_links:  # (`link.idle(now)`, its usual answer inline)
            if now >= link.ready_at or (link.tx.in_flight and not link.idle(now)):
                link.service(now)
        due = self.world.steps % self.lidar_every == 0
        for link in self._lidar_links:
            if due or (link.tx.in_flight and link.host_bytes_arrived(now)):
                link.service(now)
        for node, bus in self._can_nodes:
            for msg in node.transmit(now):
                bus.send(msg)

    def close(self) -> None:
        for _, bus in self._can_nodes:
            bus.shutdown()
        for bus in self.can.values():
            bus.shutdown()
        self.rig.close()

    def __enter__(self) -> Bench:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
