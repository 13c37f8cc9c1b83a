"""The bench in real time: the same rig paced to the wall clock, every device on OS endpoints.

Each robot's lidar and MD49 are served by a `SerialEndpoint` (a pty for C clients such as the
Slamtec SDK, RFC 2217 on 127.0.0.1 for pyserial clients with DTR and baud rate); a CAN tick node
behind an SLCAN adapter pty (python-can `slcan` clients, `sleep_after_open=0`). One
`RealtimeLoop` tick takes the physics steps due by the wall-clock time since start, lets the
autopilots drive boards no host has taken over, and services every endpoint. The endpoint map is
written as JSON: `{"robot1": {"lidar": {"pty": ..., "rfc2217": ...}, "md49": {...},
"can": {"slcan": ...}}, "robot2": {...}}` (`can` only where encoders.transport is can), with a
`link` per serial device when `link_dir` is given (`DIR/robot1-lidar`, `DIR/robot1-md49`: stable
symlinks to the current pty, which an `unplug` fault replaces). A fault schedule counts from the
loop's start, the moment the ports file has been written.
"""

from __future__ import annotations

import pathlib
import signal
import sys
from collections.abc import Callable, Sequence
from typing import TextIO

from dcl_hil.emulator.devices import DeviceFactory, TickNode, mock_devices
from dcl_hil.emulator.rig import Rig
from dcl_hil.emulator.serial_endpoint import (
    RealtimeLoop,
    SerialEndpoint,
    with_fault_stats,
    write_ports_file,
)
from dcl_hil.scenario import Scenario
from firmware_mocks.faults import Fault, FaultLog
from firmware_mocks.slcan_adapter import SlcanAdapter

LOOP_PERIOD = 0.001  # s between services: the line pacing resolution
STATUS_PERIOD = 0.5  # s between status-line refreshes


class RealtimeBench:
    """A rig whose devices are served on OS endpoints, serviced by a `RealtimeLoop`."""

    def __init__(
        self,
        scenario: Scenario,
        trial: int = 0,
        seed: int | None = None,
        *,
        devices: DeviceFactory = mock_devices,
        rfc2217: bool = True,
        faults: Sequence[Fault] = (),
        fault_log: FaultLog | None = None,
        link_dir: str | pathlib.Path | None = None,
    ) -> None:
        self.rig = Rig(scenario, trial, seed, devices=devices, faults=faults, fault_log=fault_log)
        self.fault_log = self.rig.fault_log
        self.endpoints: dict[str, dict[str, SerialEndpoint]] = {}
        self.slcan: dict[str, tuple[TickNode, SlcanAdapter]] = {}
        port = 0 if rfc2217 else None

        def link(robot: str, device: str) -> pathlib.Path | None:
            return None if link_dir is None else pathlib.Path(link_dir) / f"{robot}-{device}"

        for name, devs in self.rig.devices.items():
            md49 = self.rig.autopilots[name]
            eps = {"md49": SerialEndpoint(md49, rfc2217_port=port, link=link(name, "md49"))}
            self.endpoints[name] = eps
            if devs.lidar is not None:
                eps["lidar"] = SerialEndpoint(
                    devs.lidar, rfc2217_port=port, link=link(name, "lidar")
                )
            if devs.can_node is not None:
                bitrate = scenario.robot(name).encoders.can_bitrate
                self.slcan[name] = (devs.can_node, SlcanAdapter(bus_bitrate=bitrate))
        self.physics_behind = 0  # service calls that had to take more than one physics step

    def ports(self) -> dict[str, dict[str, dict[str, str]]]:
        """`{robot: {device: {transport: endpoint}}}`, as written to the ports file."""
        out = {r: {d: _urls(ep) for d, ep in e.items()} for r, e in self.endpoints.items()}
        for name, (_, adapter) in self.slcan.items():
            out[name]["can"] = {"slcan": adapter.path}
        return out

    def service(self, now: float) -> None:
        if self.rig.advance(now) > 1:
            self.physics_behind += 1
        self.rig.drive(now)
        for eps in self.endpoints.values():
            for ep in eps.values():
                ep.service(now)
        for node, adapter in self.slcan.values():
            adapter.service(now)  # answers the client; frames it sends have no listener here
            for msg in node.transmit(now):
                adapter.deliver(msg)

    def status(self) -> str:
        w = self.rig.world
        parts = [f"t={w.now:7.2f} s"]
        for name, eps in self.endpoints.items():
            x, y, th = w.pose(name)
            who = "host" if self.rig.autopilots[name].host_in_control else "auto"
            sent = " ".join(f"{d}:{ep.bytes_to_host}B" for d, ep in eps.items())
            if name in self.slcan:
                sent += f" can:{self.slcan[name][1].delivered}fr"
            parts.append(f"{name} ({x:5.2f},{y:5.2f},{th:+5.2f}) {who} {sent}")
        return " | ".join(parts)

    def stats(self) -> dict[str, dict[str, dict[str, int]]]:
        """`{robot: {device: counters}}`: traffic and what clients did wrong (see `ports`)."""
        out = {
            r: {d: with_fault_stats(ep.stats(), self._device(r, d)) for d, ep in e.items()}
            for r, e in self.endpoints.items()
        }
        for name, (_, adapter) in self.slcan.items():
            out[name]["can"] = adapter.stats()
        return out

    def _device(self, robot: str, device: str) -> object:
        return getattr(self.rig.devices[robot], device)

    def close(self) -> None:
        for _, adapter in self.slcan.values():
            adapter.close()
        for eps in self.endpoints.values():
            for ep in eps.values():
                ep.close()
        self.rig.close()


def _urls(ep: SerialEndpoint) -> dict[str, str]:
    return {**ep.endpoints, **({} if ep.link is None else {"link": str(ep.link)})}


def emulate(
    scenario: Scenario,
    *,
    trial: int = 0,
    seed: int | None = None,
    duration: float | None = None,
    ports_file: str | None = None,
    devices: DeviceFactory = mock_devices,
    out: TextIO = sys.stderr,
    on_ready: Callable[[RealtimeBench], None] | None = None,
    stop_on_sigterm: bool = False,
    faults: Sequence[Fault] = (),
    fault_log: FaultLog | None = None,
    link_dir: str | pathlib.Path | None = None,
) -> RealtimeBench:
    """Serve the scenario's devices in real time until `duration` (None: until Ctrl-C or, with
    `stop_on_sigterm` (main thread only), SIGTERM); the returned bench keeps its `stats()`."""
    bench = RealtimeBench(
        scenario,
        trial,
        seed,
        devices=devices,
        faults=faults,
        fault_log=fault_log,
        link_dir=link_dir,
    )
    try:
        ports = bench.ports()
        if ports_file:
            write_ports_file(ports_file, ports)
        for robot, eps in ports.items():
            for dev, urls in eps.items():
                print(f"{robot}/{dev}: " + "  ".join(f"{k} {v}" for k, v in urls.items()), file=out)
        out.flush()
        if on_ready is not None:
            on_ready(bench)
        loop = RealtimeLoop(LOOP_PERIOD)
        loop.add(bench.service)
        tty = out.isatty()
        next_status = [0.0]

        def status(now: float) -> None:
            if now >= next_status[0]:
                next_status[0] = now + (STATUS_PERIOD if tty else 5.0)
                print(("\r" if tty else "") + bench.status(), end="" if tty else "\n", file=out)
                out.flush()

        loop.add(status)
        if stop_on_sigterm:
            signal.signal(signal.SIGTERM, lambda *_: loop.stop())
        loop.run(duration)
        print(("\r" if tty else "") + bench.status(), file=out)
    finally:
        bench.close()
    return bench
