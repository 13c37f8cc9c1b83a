"""One robot's node in real time on real ports: what `dcl-hil node` runs, on the bench or a robot.

`NodeRuntime` wires the pieces the lockstep runner also uses (`dcl_hil.experiment.trial`), set
up from the scenario by `dcl_hil.node_config`: the drivers opened by URL inside a `RobotNode`, and
a `Perception` (front end and `Observer` on the robot carrying the lidar) whose belief is this
robot's own DCL(-LM) agent (`DCL(initial={id: …}, local={id}, link=…)`), which reaches the other
robots only through a `ZenohLink`. Its loop runs at `HOST_RATE_HZ`: it services the ports, lets
the perception feed the agent this robot's events in stamp order once they are `REORDER_DELAY`
old, and polls the link. In a team where a robot observes several others, every node also sends
its pose beacon over that link (`dcl_hil.estimator.beacons`, through `node_config.beacon_link`,
as the lockstep runner does) and its observer tells neighbours apart by their latest beacons.

Clock. Every time in the node — driver stamps, events, the DCL agent, the link's arrival times —
is `NodeClock`: `time.monotonic()` minus an epoch (default: the node's start). DCL messages carry
the observation time, which the partner reads on its own clock, so the nodes of a team must share
the epoch: on one host pass the same CLOCK_MONOTONIC value to every node (`--epoch`; monotonic is
system-wide on Linux); across machines use `--clock realtime` (the system clock, synchronized by
NTP/PTP) and a common epoch in Unix time. CAN frames are stamped by
python-can with `time.time()`; they are moved onto the node clock by the offset measured at start.

Initial pose [OPEN, chosen]: known, as in the paper and the runner — the scenario trial's initial
pose at t = 0 of the node clock, with `initial_beliefs`' small covariance. With
`initial_frames="unknown"` each robot starts in its own frame instead (`own_frames`, drawn
from the trial's seed, as `dcl-hil run --initial-frames unknown` draws them), its agent is a
relative-only `FramedDCL` (the map's landmarks are in a frame it does not know, so the observer
associates only the other robot), and the team aligns into the reference robot's frame through
its exchanges.

The profile is taken to run from t = 0: on the bench the emulator's autopilot drives it from
the emulator's start, and a node whose epoch is that start (`epoch_from_ports_file`) takes it
over where it is. The motion before the node's first encoder reading (a baseline, no odometry)
is not in its odometry, so the agent is predicted through that gap with the commanded (v, ω) of
the profile, under the usual process noise (`NodeSpec.predict_gap`; without it the first
interval's velocity would be extrapolated over the whole gap, which after a turn points the robot
the wrong way). A node whose epoch is its own start has a gap of one encoder period.

Motors: the node commands the trial's velocity profile through the MD49 (`--md49`), as a robot's
controller would, and stops them on exit. With `--can` the encoders are read over CAN and nothing
is commanded (there is no motor board on that bus).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import signal
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack, contextmanager
from typing import Any, TextIO

import numpy as np

from dcl_hil.drivers.encoder import md49_protocol
from dcl_hil.drivers.encoder.can import CanWheelEncoder
from dcl_hil.drivers.encoder.errors import EncoderTimeout
from dcl_hil.drivers.encoder.md49 import MD49
from dcl_hil.drivers.encoder.reader import open_can_bus, parse_can_spec
from dcl_hil.drivers.rplidar.driver import RPLidar
from dcl_hil.drivers.rplidar.errors import DeviceTimeout
from dcl_hil.errors import ConfigError, DclHilError
from dcl_hil.estimator import create
from dcl_hil.estimator.events import Event, OdometryInput, RobotObservation
from dcl_hil.estimator.framed_dcl import FramedDCL
from dcl_hil.estimator.perception import Perception
from dcl_hil.link import link_config
from dcl_hil.link.zenoh_link import DEFAULT_BASE_PORT, ZenohLink, loopback_endpoints
from dcl_hil.node import NodeOutput, RobotNode
from dcl_hil.node_config import (
    HOST_RATE_HZ,
    beacon_link,
    bootstrap_config,
    check_initial_frames,
    filter_config,
    frame_beliefs,
    initial_beliefs,
    observer_for,
    own_frames,
    reference_robot,
    robot_ids,
    wheel_geometry,
)
from dcl_hil.scenario import Scenario

METHODS = ("DCL", "DCL-LM")
LIDAR_SILENCE_S = 3.0  # no lidar byte for this long after start: the device is dead
ENCODER_SILENCE_S = 2.0  # no encoder sample for this long: the board or bus is dead
PORTS_FILE_WAIT_S = 10.0  # the emulator writes its ports file once its world is built


CLOCKS: dict[str, Callable[[], float]] = {"monotonic": time.monotonic, "realtime": time.time}


class NodeClock:
    """Seconds since `epoch` on `source` ("monotonic": CLOCK_MONOTONIC, one host; "realtime":
    the system clock, for a team on several machines with NTP/PTP-synchronized clocks)."""

    def __init__(self, epoch: float | None = None, source: str = "monotonic") -> None:
        if source not in CLOCKS:
            raise ConfigError("--clock", f"{source!r}; choose from {sorted(CLOCKS)}")
        self._now = CLOCKS[source]
        self.epoch = self._now() if epoch is None else float(epoch)

    def __call__(self) -> float:
        return self._now() - self.epoch


def epoch_from_ports_file(path: str | os.PathLike[str]) -> float:
    """The CLOCK_MONOTONIC time at which `dcl-hil emulate` wrote its ports file (≈ its t = 0),
    from the file's modification time: lets bench nodes share the emulator's time origin."""
    age = time.time() - os.stat(path).st_mtime
    return time.monotonic() - age


def devices_from_ports_file(
    path: str | os.PathLike[str], scenario: Scenario, robot: int
) -> dict[str, str]:
    """Robot `robot`'s device URLs in the ports file `dcl-hil emulate` wrote: its lidar and MD49
    over RFC 2217 or, where its CAN tick node is served (encoders.transport can), the SLCAN pty
    instead of the MD49 (the emulator's autopilot then drives the motors)."""
    names = {rid: name for name, rid in robot_ids(scenario).items()}
    if robot not in names:
        raise ConfigError("--robot", f"{robot!r} is not in {scenario.name} ({sorted(names)})")
    try:
        served = json.loads(pathlib.Path(path).read_text())[names[robot]]
        urls = {"lidar": served["lidar"]["rfc2217"]} if "lidar" in served else {}
        if "can" in served:
            urls["can"] = f"slcan:{served['can']['slcan']}"
        else:
            urls["md49"] = served["md49"]["rfc2217"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(
            "--ports-file",
            f"{str(path)!r} has no endpoints for {names[robot]} ({type(exc).__name__}: {exc}); "
            "give the file `dcl-hil emulate --ports-file` writes",
        ) from None
    return urls


class _CanOnNodeClock:
    """A `CanWheelEncoder` whose samples are re-stamped from python-can's wall clock."""

    def __init__(self, encoder: Any, clock: NodeClock) -> None:
        self.encoder = encoder
        self.offset = time.time() - clock()

    def poll(self) -> list:
        out = []
        for ticks in self.encoder.poll():
            device = None if ticks.device_time is None else ticks.device_time - self.offset
            out.append(
                dataclasses.replace(ticks, stamp=ticks.stamp - self.offset, device_time=device)
            )
        return out


@dataclasses.dataclass(frozen=True)
class NodeSpec:
    """What `dcl-hil node` was asked to run (validated by `NodeRuntime` before anything opens)."""

    scenario: Scenario
    robot: int
    trial: int = 0
    lidar: str | None = None
    md49: str | None = None
    can: str | None = None
    listen: Sequence[str] | None = None  # None: `loopback_endpoints`
    connect: Sequence[str] | None = None
    base_port: int = DEFAULT_BASE_PORT
    impairment: str | None = None  # a link preset layered on the received messages
    method: str = "DCL-LM"
    epoch: float | None = None
    clock: str = "monotonic"  # the epoch's time base (`NodeClock`)
    seed: int = 0
    predict_gap: bool = True  # predict along the profile until the first encoder baseline
    initial_frames: str = "known"  # or "unknown": own frames, aligned through the exchanges


def with_ports_file(spec: NodeSpec, path: str | os.PathLike[str]) -> NodeSpec:
    """`spec` with the devices and the epoch `dcl-hil emulate` wrote to its ports file, where
    `spec` gives none (an explicit --md49/--can replaces the file's encoder source). A node
    started right after `dcl-hil emulate …&` waits for the file, saying so."""
    path = pathlib.Path(path)
    if not path.exists():
        print(
            f"waiting up to {PORTS_FILE_WAIT_S:g} s for {path} (dcl-hil emulate)", file=sys.stderr
        )
        deadline = time.monotonic() + PORTS_FILE_WAIT_S
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
    served = devices_from_ports_file(path, spec.scenario, spec.robot)
    if spec.md49 or spec.can:
        served = {k: v for k, v in served.items() if k == "lidar"}
    return dataclasses.replace(
        spec,
        lidar=spec.lidar or served.get("lidar"),
        md49=spec.md49 or served.get("md49"),
        can=spec.can or served.get("can"),
        epoch=epoch_from_ports_file(path) if spec.epoch is None else spec.epoch,
    )


class NodeRuntime:
    """One robot's node: devices, front end, observer, DCL agent and link (a context manager)."""

    def __init__(self, spec: NodeSpec) -> None:
        self.spec = spec
        scenario = spec.scenario
        scenario.trial(spec.trial)
        ids = robot_ids(scenario)
        names = {rid: name for name, rid in ids.items()}
        if spec.robot not in names:
            raise ConfigError(
                "--robot", f"{spec.robot!r} is not in {scenario.name} ({sorted(names)})"
            )
        if (spec.md49 is None) == (spec.can is None):
            raise ConfigError("--md49/--can", "give exactly one encoder source")
        if spec.method not in METHODS:
            raise ConfigError("--method", f"{spec.method!r}; choose from {list(METHODS)}")
        self.unknown_frames = check_initial_frames(spec.initial_frames) == "unknown"
        if self.unknown_frames and spec.method != "DCL":
            raise ConfigError(
                "--method",
                f"{spec.method!r} with --initial-frames unknown: only DCL (landmark updates need "
                "the map frame, which a robot in its own frame does not know)",
            )
        robot = scenario.robot(names[spec.robot])
        if spec.lidar is not None and robot.lidar is None:
            raise ConfigError("--lidar", f"{robot.name} carries no lidar in {scenario.name}")
        if spec.impairment is not None:
            link_config(spec.impairment)
        if spec.can is not None:
            parse_can_spec(spec.can)
        self.rid, self.robot = spec.robot, robot
        self.clock = NodeClock(spec.epoch, spec.clock)
        listen, connect = loopback_endpoints(spec.robot, sorted(names), spec.base_port)
        listen = list(spec.listen) if spec.listen is not None else listen
        connect = list(spec.connect) if spec.connect is not None else connect
        self.endpoints = {"listen": listen, "connect": connect}
        self._stack = ExitStack()
        self.close_failures: dict[str, str] = {}  # device → what its close raised
        try:
            self._open(scenario)
        except BaseException:
            self._stack.close()
            raise
        self._estimates: list[dict] = []
        self.counts = {"odometry": 0, "scans": 0, "robot_observations": 0}

    def _open(self, scenario: Scenario) -> None:
        spec, robot = self.spec, self.robot
        try:
            self.link = ZenohLink(
                [spec.robot],
                listen=self.endpoints["listen"],
                connect=self.endpoints["connect"],
                impairment=spec.impairment,
                seed=spec.seed,
                clock=self.clock,
            )
        except ConfigError:
            raise
        except Exception as exc:  # zenoh.ZError: a port in use, a bad locator
            raise DclHilError(
                f"cannot open the Zenoh link (listen {self.endpoints['listen']}, connect "
                f"{self.endpoints['connect']}): {exc}; check that the listen ports are free"
            ) from exc
        self._stack.callback(self._close_quietly, "link", self.link.close)
        self.beacons = beacon_link(scenario, self.rid, self.link)  # the agent's link, minus beacons
        config = filter_config(scenario)
        if self.unknown_frames:
            frames = own_frames(scenario, scenario.trial(spec.trial).seed)
            own = frame_beliefs(scenario, spec.trial, frames)[self.rid]
            self.dcl = FramedDCL(
                {self.rid: own}, 0.0, config, link=self.beacons, local={self.rid},
                reference=reference_robot(scenario), bootstrap=bootstrap_config(scenario),
            )  # fmt: skip
        else:
            initial = initial_beliefs(scenario, spec.trial)
            self.dcl = create(
                spec.method, {self.rid: initial[self.rid]}, 0.0, config, link=self.beacons,
                local={self.rid},
            )  # fmt: skip
        md49 = can = lidar = None
        if spec.md49 is not None:
            md49 = MD49(spec.md49, baudrate=robot.encoders.md49_baudrate, clock=self.clock)
            self._stack.callback(self._close_quietly, "md49", md49.close)
        else:
            can = self._open_can()
        detector = observer = None
        if spec.lidar is not None:
            lidar = RPLidar(spec.lidar, baudrate=robot.lidar.baudrate, clock=self.clock)
            self._stack.callback(self._close_quietly, "lidar", lidar.close)
            observing = observer_for(scenario, self.rid, use_map=not self.unknown_frames)
            detector, observer = observing or (None, None)
        self.perception = Perception(
            self.rid, self.dcl, observer, detector, on_fused=self._fused,
            neighbours=self.beacons.around,
        )  # fmt: skip
        trial = scenario.trials[spec.trial]
        self.node = RobotNode(
            self.rid,
            wheel_geometry(robot),
            md49=md49,
            can=can,
            lidar=lidar,
            command=(lambda t: trial.command(robot.name, t)) if md49 is not None else None,
            lidar_mode=scenario.lidar.mode,
            poll_period=1.0 / robot.encoders.rate_hz,
        )

    def _open_can(self) -> _CanOnNodeClock:
        bus = open_can_bus(self.spec.can, self.robot.encoders.can_bitrate)
        self._stack.callback(self._close_quietly, "can", bus.shutdown)
        return _CanOnNodeClock(CanWheelEncoder(bus), self.clock)

    # -- the loop ----------------------------------------------------------------------------
    def start(self) -> None:
        self.node.start(self.clock())
        self._started = self.clock()
        self._last_odometry = self._started

    def step(self, now: float) -> list[dict]:
        """One host-loop iteration at `now`; returns the estimates produced (one per odometry)."""
        self._consume(self.node.step(now), now)
        estimates, self._estimates = self._estimates, []
        while self.dcl.poll(now):
            pass
        self._watchdog(now)
        return estimates

    def _consume(self, out: NodeOutput, now: float) -> None:
        if out.odometry and self.counts["odometry"] == 0 and self.spec.predict_gap:
            first = out.odometry[0]
            for event in self._profile_inputs(first.t - first.dt):  # older than anything pending
                self.dcl.process(event)
        if out.odometry:
            self.counts["odometry"] += len(out.odometry)
            self._last_odometry = self.clock()
        events = self.perception.step(out.odometry, out.scans, now)
        if self.beacons.due(now):
            self.beacons.broadcast(*self.dcl.estimate(self.rid, now), now)
        self.counts["scans"] += len(out.scans)
        self.counts["robot_observations"] += sum(isinstance(e, RobotObservation) for e in events)

    def _profile_inputs(self, until: float) -> list[OdometryInput]:
        """The commanded profile from t = 0 to the first encoder baseline, as interval inputs
        (one per segment end): the motion the encoders have not reported."""
        out, end = [], 0.0
        for seg in self.spec.scenario.trials[self.spec.trial].motion.get(self.robot.name, ()):
            if end >= until:
                break
            end = min(end + seg.duration, until)
            out.append(OdometryInput(self.rid, end, seg.v, seg.w))
        if end < until:
            out.append(OdometryInput(self.rid, until, 0.0, 0.0))
        return out

    def _fused(self, event: Event) -> None:
        """The agent has taken `event`: one estimate per odometry input, as the agent is now."""
        if isinstance(event, OdometryInput):
            self._estimates.append(self.estimate(event.t))

    def _watchdog(self, now: float) -> None:
        lidar = self.node.lidar
        silent = lidar is not None and lidar.decoder.bytes_fed == 0
        if silent and now - self._started > LIDAR_SILENCE_S:
            raise DeviceTimeout(
                f"RPLIDAR on {self.spec.lidar}: no scan data {LIDAR_SILENCE_S} s after the "
                f"scan request; check the URL, the baud rate ({self.robot.lidar.baudrate}), "
                "power and that the motor spins"
            )
        if now - self._last_odometry > ENCODER_SILENCE_S:
            source = f"MD49 on {self.spec.md49}" if self.spec.md49 else f"CAN {self.spec.can}"
            raise EncoderTimeout(
                f"{source}: no encoder sample for {ENCODER_SILENCE_S} s; check the URL, the baud "
                "rate or bit rate, the supply and the wiring"
            )

    def estimate(self, t: float) -> dict:
        """The agent's live belief as a JSON-ready record (t, pose, covariance diagonal, link)."""
        x, P = self.dcl.estimate(self.rid)
        comm = self.dcl.comm_stats()
        fused = self.dcl.accounting.as_dict()
        record = {
            "robot": self.rid,
            "t": round(t, 4),
            "x": float(x[0]),
            "y": float(x[1]),
            "theta": float(x[2]),
            "cov": [float(v) for v in np.diag(P)],
            "sent": int(comm["messages"]),
            "received": self._received(),
            "exchanges": self.dcl.agents[self.rid].exchanges,
            "timeouts": int(comm["timeouts"]),
            "fused": {k: v.get("fused", 0) for k, v in fused.items()},
            "robot_observations": self.counts["robot_observations"],
            "beacons": {k: self.beacons.counts[k] for k in ("sent", "heard")},
        }
        if self.unknown_frames:  # the pose is in the reference robot's frame once aligned
            record["aligned"] = self.rid in self.dcl.aligned_at
        return record

    def _received(self) -> int:
        """Messages handed to the agent (after the impairment model, when one is layered)."""
        model = self.link.impairment
        return (model.stats if model is not None else self.link.stats).total().delivered_msgs

    def stop_motors(self) -> None:
        md49 = self.node.md49
        if md49 is not None:
            md49.set_speeds(md49_protocol.speed_units(0.0), md49_protocol.speed_units(0.0))

    def close(self) -> None:
        """Stop the motors and close every device, each even if another's connection died."""
        try:
            self._close_quietly("motor stop", self.stop_motors)
        finally:
            self._stack.close()

    def _close_quietly(self, what: str, close: Callable[[], object]) -> None:
        """Run one device's close; if its connection already died (pyserial then raises
        SerialException, OSError or worse from its reader thread), say so in one line and go on."""
        try:
            close()
        except Exception as exc:
            self.close_failures[what] = f"{type(exc).__name__}: {exc}"
            print(
                f"dcl-hil node: {what} at close: {type(exc).__name__}: {exc} "
                "(its connection was already gone)",
                file=sys.stderr,
            )

    def __enter__(self) -> NodeRuntime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def status_line(est: dict) -> str:
    sd = [math.sqrt(max(v, 0.0)) for v in est["cov"]]
    return (
        f"robot{est['robot']} t={est['t']:7.2f} s  x={est['x']:6.3f} y={est['y']:6.3f} "
        f"θ={est['theta']:+6.3f}  σ=({sd[0]:.3f},{sd[1]:.3f},{sd[2]:.3f})  "
        f"msgs tx {est['sent']} rx {est['received']}  exchanges {est['exchanges']}  "
        f"fused {est['fused']}"
    )


@contextmanager
def _stop_on_signals(stop: Callable[[], None]):
    """SIGINT/SIGTERM end the loop cleanly (previous handlers restored afterwards)."""
    old = {s: signal.signal(s, lambda *_: stop()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def run_node(
    spec: NodeSpec,
    *,
    duration: float | None = None,
    json_lines: bool = False,
    out: TextIO = sys.stdout,
) -> dict:
    """Run the node until `duration` s of node time, SIGINT or SIGTERM; return the last estimate.

    Prints one status line per second, or one JSON object per estimate with `json_lines`.
    """
    if duration is not None and not duration > 0:
        raise ConfigError("--duration", f"{duration!r} must be > 0 s")
    stopped = [False]
    last: dict = {}
    with NodeRuntime(spec) as rt, _stop_on_signals(lambda: stopped.__setitem__(0, True)):
        period = 1.0 / HOST_RATE_HZ
        t_end = None if duration is None else rt.clock() + duration
        rt.start()
        next_status = rt.clock() + 1.0
        while not stopped[0]:
            now = rt.clock()
            if t_end is not None and now >= t_end:
                break
            for est in rt.step(now):
                last = est
                if json_lines:
                    print(json.dumps(est), file=out, flush=True)
            if not json_lines and last and now >= next_status:
                next_status += 1.0
                print(status_line(last), file=out, flush=True)
            delay = period - (rt.clock() - now)
            if delay > 0:
                time.sleep(delay)
    return last
