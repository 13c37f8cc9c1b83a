"""The scenario file: room, landmarks, robots, sensors, motion, trial protocol and link model.

A scenario is YAML read with a safe loader that refuses repeated keys (`_scenario_yaml`) and
turned into frozen dataclasses. Every field is checked once, here: an unknown key, a bad value,
a size or count beyond the `MAX_*` limits, or a start pose overlapping a wall, obstacle,
landmark or another robot (`_scenario_placement`) raises `ConfigError(field, message)` whose
field is the dotted path (`robots[1].wheels.diameter`) and whose message quotes the value and
says what is allowed, so the CLI prints one line and exits 2.

Frames and units: the room frame has its origin at the south-west inner corner, x along the 6 m
width, y along the 7 m length, z up; headings are radians counter-clockwise (REP 103). Lengths are
metres, times seconds, angles in the file are radians unless the key ends in `_deg`.

Motion is a list of piecewise-constant (duration, v, ω) body-velocity commands per robot and trial;
after the last segment the command is (0, 0). The robot executes them through its MD49 board (see
`dcl_hil.emulator.autopilot`), so the MD49's acceleration ramp and speed quantization shape the
actual motion, as on the real robot.
"""

from __future__ import annotations

import pathlib
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from dcl_hil._scenario_fields import Node as _Node
from dcl_hil._scenario_fields import number as _number
from dcl_hil._scenario_fields import show as _show
from dcl_hil._scenario_fields import triple as _triple
from dcl_hil._scenario_placement import check_start_poses
from dcl_hil._scenario_team import expand_team
from dcl_hil._scenario_yaml import read_yaml
from dcl_hil.errors import ConfigError

SCENARIO_DIR = pathlib.Path(__file__).resolve().parent / "scenarios"
DEFAULT_SCENARIO = "paper-experiment"
LIDAR_MODES = ("Standard", "Express", "Boost", "Sensitivity", "Stability")
ENCODER_TRANSPORTS = ("md49", "can")


# -- the typed scenario -------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Box:
    """A static box obstacle: centre (x, y), footprint size_x × size_y, yaw, height."""

    x: float
    y: float
    size_x: float
    size_y: float
    yaw: float = 0.0
    height: float = 1.0


@dataclass(frozen=True, slots=True)
class Room:
    """Walls enclosing width (x) × length (y); inner faces at x=0, x=width, y=0, y=length."""

    width: float
    length: float
    wall_height: float
    wall_thickness: float
    obstacles: tuple[Box, ...]


@dataclass(frozen=True, slots=True)
class Landmark:
    """A known static cylinder (the paper's L_k)."""

    id: int
    x: float
    y: float
    diameter: float
    height: float


@dataclass(frozen=True, slots=True)
class Pose2D:
    x: float
    y: float
    theta: float


@dataclass(frozen=True, slots=True)
class LidarMount:
    """Where the RPLIDAR's optical centre sits on base_link (x forward, y left, z up, yaw CCW)."""

    x: float
    y: float
    z: float
    yaw: float
    baudrate: int


@dataclass(frozen=True, slots=True)
class CylinderTarget:
    """The dynamic landmark a robot carries: a vertical cylinder centred at (x, y) on base_link."""

    diameter: float
    height: float
    x: float
    y: float


@dataclass(frozen=True, slots=True)
class Chassis:
    length: float
    width: float
    height: float
    mass: float


@dataclass(frozen=True, slots=True)
class Wheels:
    """Nominal geometry (what the estimator assumes) and the true deviations the world uses.

    The world builds wheels of diameter `diameter·left_scale` / `diameter·right_scale` at a track of
    `track·track_scale`; counts come from those true wheels, so odometry with the nominal values
    carries the systematic error (UMBmark E_d = right_scale/left_scale, E_b = track_scale).
    """

    diameter: float
    track: float
    width: float
    left_scale: float
    right_scale: float
    track_scale: float

    def true_radius(self, side: Literal["left", "right"]) -> float:
        return 0.5 * self.diameter * (self.left_scale if side == "left" else self.right_scale)

    @property
    def true_track(self) -> float:
        return self.track * self.track_scale


@dataclass(frozen=True, slots=True)
class Traction:
    """Contact and motor parameters that produce physical slip, plus a random slip term.

    `slip_sigma`: relative std of wheel rotation not matched by body motion, drawn per encoder
    period (1/6 s) per wheel from the noise RNG — the reference's "displacement × N(1, σ)" model,
    applied to the counted angle so the physics sequence is never perturbed by noise.
    """

    lateral_friction: float
    rolling_friction: float
    spinning_friction: float
    max_torque: float
    slip_sigma: float


@dataclass(frozen=True, slots=True)
class Encoders:
    """How the host reads the counts: `md49` (GET ENCODERS) or `can` (the tick node).

    The MD49 board is always present: it drives the motors in both cases.
    """

    transport: Literal["md49", "can"]
    counts_per_rev: int
    md49_baudrate: int
    can_bitrate: int
    rate_hz: float


@dataclass(frozen=True, slots=True)
class Robot:
    name: str
    chassis: Chassis
    wheels: Wheels
    traction: Traction
    encoders: Encoders
    lidar: LidarMount | None
    target: CylinderTarget | None


@dataclass(frozen=True, slots=True)
class LidarSensor:
    """Lidar behaviour shared by every lidar in the scenario.

    `range_sigma` [m] and `angle_sigma_deg` are the paper's σ_d and σ_φ. Each range gets N(0, σ_d);
    each revolution is cast rotated by one N(0, σ_φ) draw (the bearing error of what is extracted
    from that scan), and each ray additionally by N(0, `beam_angle_sigma_deg`) of its own. Returns
    closer than `min_range` or farther than `max_range` read 0 (no return); `dropout` is the chance
    a valid return is lost.
    """

    mode: str
    scan_hz: float
    range_sigma: float
    angle_sigma_deg: float
    beam_angle_sigma_deg: float
    min_range: float
    max_range: float
    dropout: float


@dataclass(frozen=True, slots=True)
class Physics:
    rate_hz: float
    solver_iterations: int
    ground_truth_hz: float

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class Segment:
    """Hold body velocity command (v [m/s], w [rad/s]) for `duration` seconds."""

    duration: float
    v: float
    w: float


@dataclass(frozen=True, slots=True)
class Trial:
    seed: int
    initial: Mapping[str, Pose2D]
    motion: Mapping[str, tuple[Segment, ...]]

    def command(self, robot: str, t: float) -> tuple[float, float]:
        """The (v, ω) command for `robot` at time `t` (0, 0 after the last segment)."""
        end = 0.0
        for seg in self.motion.get(robot, ()):
            end += seg.duration
            if t < end:
                return seg.v, seg.w
        return 0.0, 0.0


@dataclass(frozen=True, slots=True)
class Protocol:
    """`steps` estimator steps of `step` seconds per trial (the paper: 130 × 0.166 s)."""

    trials: int
    steps: int
    step: float
    seed: int

    @property
    def duration(self) -> float:
        return self.steps * self.step


@dataclass(frozen=True, slots=True)
class GilbertElliott:
    """Bursty loss: per-message transitions good→bad and bad→good; loss probability while bad."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_in_bad: float


@dataclass(frozen=True, slots=True)
class LinkModel:
    """The inter-robot link's impairments, consumed by the runtime's `Link` (not the emulator).

    latency/jitter [s], i.i.d. `loss` probability, `burst` (Gilbert–Elliott) loss, `bandwidth`
    [bytes/s, 0 = unlimited], `outages` as (start, end) seconds of trial time with no delivery.
    """

    latency: float
    jitter: float
    loss: float
    burst: GilbertElliott
    bandwidth: float
    outages: tuple[tuple[float, float], ...]


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str
    physics: Physics
    room: Room
    landmarks: tuple[Landmark, ...]
    robots: tuple[Robot, ...]
    lidar: LidarSensor
    protocol: Protocol
    trials: tuple[Trial, ...]
    link: LinkModel
    source: str = ""

    def robot(self, name: str) -> Robot:
        for r in self.robots:
            if r.name == name:
                return r
        raise ConfigError(
            "robots", f"no robot named {name!r}; have {[r.name for r in self.robots]}"
        )

    def trial(self, k: int) -> Trial:
        if not 0 <= k < len(self.trials):
            raise ConfigError(
                "trial",
                f"{k!r} is out of range; this scenario has trials 0..{len(self.trials) - 1}",
            )
        return self.trials[k]

    def trial_count(self, wanted: int | None, field: str = "--trials") -> int:
        """`wanted` of the first trials (None: all); never more than defined (each its own run)."""
        count = len(self.trials) if wanted is None else wanted
        if not 1 <= count <= len(self.trials):
            raise ConfigError(
                field,
                f"{count!r} is not within 1..{len(self.trials)}, the trials {self.name!r} has",
            )
        return count


# -- limits: a file beyond these is a mistake, refused before any work ------------------------
MAX_ROBOTS = 16  # one PyBullet collision-group bit each (4 << i, see emulator.robot.ROBOT_MASK)
MAX_LANDMARKS = 1000
MAX_OBSTACLES = 1000
MAX_TRIALS = 1000
MAX_STEPS = 100_000
MAX_TRIAL_S = 3600.0  # simulated seconds per trial (steps × step)
MAX_SEGMENTS = 10_000  # motion segments per robot and trial
MAX_OUTAGES = 10_000
MAX_LANDMARK_ID = 0xFFFF  # a DetectionUpload carries it as uint16
MAX_SEED = 2**63 - 1  # fits every int64 it meets
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")  # names become file and topic names


# -- sections -----------------------------------------------------------------------------------
def _name(n: _Node, key: str) -> str:
    value = n.text(key)
    if not _NAME.fullmatch(value):
        raise ConfigError(
            n.at(key), f"{value[:64]!r} must be 1–64 letters, digits, '.', '_' or '-'"
        )
    return value


def _physics(n: _Node) -> Physics:
    p = Physics(
        rate_hz=n.num("rate_hz", 240.0, lo=60.0, hi=2000.0),
        solver_iterations=n.integer("solver_iterations", 50, lo=1, hi=1000),
        ground_truth_hz=n.num("ground_truth_hz", 120.0, lo=1.0, hi=2000.0),
    )
    n.done()
    ratio = p.rate_hz / p.ground_truth_hz
    if ratio < 1.0 or abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            n.at("ground_truth_hz"), f"{p.ground_truth_hz!r} must divide rate_hz {p.rate_hz:g}"
        )
    return p


def _box(field: str, data: Any) -> Box:
    n = _Node(data, field)
    box = Box(
        x=n.num("x"),
        y=n.num("y"),
        size_x=n.num("size_x", lo=0.0, lo_open=True, hi=100.0),
        size_y=n.num("size_y", lo=0.0, lo_open=True, hi=100.0),
        yaw=n.num("yaw", 0.0),
        height=n.num("height", 1.0, lo=0.0, lo_open=True, hi=100.0),
    )
    n.done()
    return box


def _room(n: _Node) -> Room:
    room = Room(
        width=n.num("width", lo=0.5, hi=100.0),
        length=n.num("length", lo=0.5, hi=100.0),
        wall_height=n.num("wall_height", 1.0, lo=0.0, lo_open=True, hi=100.0),
        wall_thickness=n.num("wall_thickness", 0.1, lo=0.0, lo_open=True, hi=10.0),
        obstacles=tuple(_box(f, d) for f, d in n.items("obstacles", [], most=MAX_OBSTACLES)),
    )
    n.done()
    for i, b in enumerate(room.obstacles):
        if not (0 <= b.x <= room.width and 0 <= b.y <= room.length):
            raise ConfigError(
                f"{n.at('obstacles')}[{i}]",
                f"centre ({b.x:g}, {b.y:g}) is outside the room "
                f"[0, {room.width:g}] × [0, {room.length:g}]",
            )
    return room


def _landmarks(items: list[tuple[str, Any]], room: Room) -> tuple[Landmark, ...]:
    out, seen = [], set()
    for field, data in items:
        n = _Node(data, field)
        lm = Landmark(
            id=n.integer("id", lo=0, hi=MAX_LANDMARK_ID),
            x=n.num("x", lo=0.0, hi=room.width),
            y=n.num("y", lo=0.0, hi=room.length),
            diameter=n.num("diameter", lo=0.0, lo_open=True, hi=10.0),
            height=n.num("height", 1.0, lo=0.0, lo_open=True, hi=100.0),
        )
        n.done()
        if lm.id in seen:
            raise ConfigError(n.at("id"), f"{lm.id!r} is used by another landmark")
        seen.add(lm.id)
        out.append(lm)
    return tuple(out)


def _chassis(c: _Node) -> Chassis:
    chassis = Chassis(
        length=c.num("length", 0.36, lo=0.05, hi=2.0),
        width=c.num("width", 0.24, lo=0.05, hi=2.0),
        height=c.num("height", 0.10, lo=0.01, hi=1.0),
        mass=c.num("mass", 6.0, lo=0.1, hi=1000.0),
    )
    c.done()
    return chassis


def _wheels(w: _Node, chassis: Chassis) -> Wheels:
    wheels = Wheels(
        diameter=w.num("diameter", 0.125, lo=0.01, hi=1.0),
        track=w.num("track", 0.34, lo=0.05, hi=2.0),
        width=w.num("width", 0.028, lo=0.005, hi=0.5),
        left_scale=w.num("left_scale", 1.0, lo=0.9, hi=1.1),
        right_scale=w.num("right_scale", 1.0, lo=0.9, hi=1.1),
        track_scale=w.num("track_scale", 1.0, lo=0.9, hi=1.1),
    )
    w.done()
    if wheels.track <= wheels.width:
        raise ConfigError(
            w.at("track"), f"{wheels.track!r} must exceed the wheel width {wheels.width:g}"
        )
    if wheels.track - wheels.width < chassis.width:
        raise ConfigError(
            w.at("track"),
            f"{wheels.track!r} puts the wheels inside the "
            f"{chassis.width:g} m chassis; need track - width >= chassis.width",
        )
    return wheels


def _traction(t: _Node) -> Traction:
    traction = Traction(
        lateral_friction=t.num("lateral_friction", 1.0, lo=0.0, lo_open=True, hi=10.0),
        rolling_friction=t.num("rolling_friction", 0.0, lo=0.0, hi=10.0),
        spinning_friction=t.num("spinning_friction", 0.0, lo=0.0, hi=10.0),
        max_torque=t.num("max_torque", 1.57, lo=0.0, lo_open=True, hi=1000.0),
        slip_sigma=t.num("slip_sigma", 0.0, lo=0.0, hi=0.5),
    )
    t.done()
    return traction


def _encoders(e: _Node) -> Encoders:
    encoders = Encoders(
        transport=e.text("transport", "md49", choices=ENCODER_TRANSPORTS),  # type: ignore[arg-type]
        counts_per_rev=e.integer("counts_per_rev", 980, lo=1, hi=1_000_000),
        md49_baudrate=int(e.num("md49_baudrate", 38400)),
        can_bitrate=e.integer("can_bitrate", 500000, lo=10000, hi=1_000_000),
        rate_hz=e.num("rate_hz", 6.0, lo=0.0, lo_open=True, hi=100.0),
    )
    if encoders.md49_baudrate not in (9600, 38400):
        raise ConfigError(
            e.at("md49_baudrate"),
            f"{encoders.md49_baudrate!r} is not 9600 or 38400 (the MD49 jumper)",
        )
    e.done()
    return encoders


def _lidar_mount(m: _Node, chassis: Chassis, default_baud: int) -> LidarMount:
    lidar = LidarMount(
        x=m.num("x", 0.0, lo=-2.0, hi=2.0),
        y=m.num("y", 0.0, lo=-2.0, hi=2.0),
        z=m.num("z", lo=0.0, lo_open=True, hi=5.0),
        yaw=m.num("yaw", 0.0),
        baudrate=m.integer("baudrate", default_baud, lo=9600, hi=4_000_000),
    )
    m.done()
    if lidar.z <= chassis.height:
        raise ConfigError(
            m.at("z"), f"{lidar.z!r} must be above the chassis top {chassis.height:g} m"
        )
    return lidar


def _target(m: _Node) -> CylinderTarget:
    target = CylinderTarget(
        diameter=m.num("diameter", lo=0.0, lo_open=True, hi=2.0),
        height=m.num("height", 0.4, lo=0.0, lo_open=True, hi=5.0),
        x=m.num("x", 0.0, lo=-2.0, hi=2.0),
        y=m.num("y", 0.0, lo=-2.0, hi=2.0),
    )
    m.done()
    return target


def _robot(field: str, data: Any, lidar_default_baud: int) -> Robot:
    n = _Node(data, field)
    name = _name(n, "name")
    chassis = _chassis(n.child("chassis", {}))
    wheels = _wheels(n.child("wheels", {}), chassis)
    traction = _traction(n.child("traction", {}))
    encoders = _encoders(n.child("encoders", {}))
    lidar = None
    if n.raw("lidar", None) is not None:
        lidar = _lidar_mount(n.child("lidar"), chassis, lidar_default_baud)
    target = _target(n.child("target")) if n.raw("target", None) is not None else None
    n.done()
    return Robot(name, chassis, wheels, traction, encoders, lidar, target)


def _lidar(n: _Node) -> LidarSensor:
    s = LidarSensor(
        mode=n.text("mode", "Sensitivity", choices=LIDAR_MODES),
        scan_hz=n.num("scan_hz", 10.0, lo=5.0, hi=15.0),
        range_sigma=n.num("range_sigma", 0.02, lo=0.0, hi=1.0),
        angle_sigma_deg=n.num("angle_sigma_deg", 2.0, lo=0.0, hi=10.0),
        beam_angle_sigma_deg=n.num("beam_angle_sigma_deg", 0.0, lo=0.0, hi=10.0),
        min_range=n.num("min_range", 0.15, lo=0.0, hi=16.0),
        max_range=n.num("max_range", 12.0, lo=0.0, lo_open=True, hi=16.0),
        dropout=n.num("dropout", 0.0, lo=0.0, hi=1.0),
    )
    n.done()
    if s.min_range >= s.max_range:
        raise ConfigError(
            n.at("min_range"), f"{s.min_range!r} must be below max_range {s.max_range:g}"
        )
    return s


def _protocol(n: _Node) -> Protocol:
    p = Protocol(
        trials=n.integer("trials", lo=1, hi=MAX_TRIALS),
        steps=n.integer("steps", lo=1, hi=MAX_STEPS),
        step=n.num("step", lo=0.0, lo_open=True, hi=60.0),
        seed=n.integer("seed", 0, lo=0, hi=MAX_SEED - MAX_TRIALS),
    )
    n.done()
    if p.duration > MAX_TRIAL_S:
        raise ConfigError(
            n.at("steps"),
            f"{p.steps} × step {p.step:g} s is {p.duration:g} s per trial; "
            f"at most {MAX_TRIAL_S:g} s allowed",
        )
    return p


def _segments(items: list[tuple[str, Any]]) -> tuple[Segment, ...]:
    segs = []
    for f, d in items:
        dur, v, w = _triple(d, f, "duration, v, w")
        if not 0 < dur <= MAX_TRIAL_S:
            raise ConfigError(f"{f}[0]", f"duration {dur!r} must be > 0 and <= {MAX_TRIAL_S:g}")
        if abs(v) > 0.8:
            raise ConfigError(f"{f}[1]", f"v {v!r} exceeds the EMG49's 0.8 m/s at 122 rpm")
        if abs(w) > 4.0:
            raise ConfigError(f"{f}[2]", f"w {w!r} must be within ±4 rad/s")
        segs.append(Segment(dur, v, w))
    return tuple(segs)


def _trial(
    field: str, data: Any, index: int, scenario_seed: int, robots: tuple[Robot, ...], room: Room
) -> Trial:
    n = _Node(data, field)
    names = [r.name for r in robots]
    seed = n.integer("seed", scenario_seed + index, lo=0, hi=MAX_SEED)
    init = n.child("initial")
    initial = {}
    for name in names:
        x, y, th = _triple(init.raw(name), init.at(name), "x, y, theta")
        if not (0.0 < x < room.width and 0.0 < y < room.length):
            raise ConfigError(
                init.at(name),
                f"({x:g}, {y:g}) is outside the room (0, {room.width:g}) × (0, {room.length:g})",
            )
        initial[name] = Pose2D(x, y, th)
    init.done()
    mot = n.child("motion", {})
    motion = {name: _segments(mot.items(name, [], most=MAX_SEGMENTS)) for name in names}
    mot.done()
    n.done()
    return Trial(seed=seed, initial=initial, motion=motion)


def _link(n: _Node) -> LinkModel:
    b = n.child("burst", {})
    burst = GilbertElliott(
        p_good_to_bad=b.num("p_good_to_bad", 0.0, lo=0.0, hi=1.0),
        p_bad_to_good=b.num("p_bad_to_good", 1.0, lo=0.0, hi=1.0),
        loss_in_bad=b.num("loss_in_bad", 1.0, lo=0.0, hi=1.0),
    )
    b.done()
    outages = []
    for f, d in n.items("outages", [], most=MAX_OUTAGES):
        if not isinstance(d, list) or len(d) != 2:
            raise ConfigError(f, f"{_show(d)} must be [start, end]")
        t0 = _number(d[0], f"{f}[0]", lo=0.0, hi=MAX_TRIAL_S)
        t1 = _number(d[1], f"{f}[1]", lo=0.0, hi=MAX_TRIAL_S)
        if t1 <= t0:
            raise ConfigError(f, f"end {t1!r} must be after start {t0!r}")
        outages.append((t0, t1))
    link = LinkModel(
        latency=n.num("latency", 0.0, lo=0.0, hi=60.0),
        jitter=n.num("jitter", 0.0, lo=0.0, hi=60.0),
        loss=n.num("loss", 0.0, lo=0.0, hi=1.0),
        burst=burst,
        bandwidth=n.num("bandwidth", 0.0, lo=0.0, hi=1e12),
        outages=tuple(outages),
    )
    n.done()
    return link


def _robots(items: list[tuple[str, Any]]) -> tuple[Robot, ...]:
    robots = tuple(_robot(f, d, 115200) for f, d in items)
    if not robots:
        raise ConfigError("robots", "needs at least one robot")
    seen: set[str] = set()
    for i, r in enumerate(robots):
        if r.name in seen:
            raise ConfigError(f"robots[{i}].name", f"{r.name!r} is used by another robot")
        seen.add(r.name)
    return robots


def parse_scenario(data: Any, *, source: str = "") -> Scenario:
    """Validate plain YAML data into a `Scenario` (raises `ConfigError`)."""
    n = _Node(data, "")
    name = _name(n, "name")
    description = n.text("description", "")
    physics = _physics(n.child("physics", {}))
    room = _room(n.child("room"))
    landmarks = _landmarks(n.items("landmarks", [], most=MAX_LANDMARKS), room)
    lidar = _lidar(n.child("lidar", {}))
    robots = _robots(n.items("robots", most=MAX_ROBOTS))
    protocol = _protocol(n.child("protocol"))
    trial_items = n.items("trials", most=MAX_TRIALS)
    if len(trial_items) != protocol.trials:
        raise ConfigError(
            "trials", f"has {len(trial_items)} entries but protocol.trials is {protocol.trials}"
        )
    trials = tuple(
        _trial(f, d, i, protocol.seed, robots, room) for i, (f, d) in enumerate(trial_items)
    )
    for (field, _), trial in zip(trial_items, trials, strict=True):
        check_start_poses(f"{field}.initial", trial.initial, robots, room, landmarks)
    link = _link(n.child("link", {}))
    n.done()
    return Scenario(
        name, description, physics, room, landmarks, robots, lidar, protocol, trials, link, source
    )


def packaged_scenarios() -> list[str]:
    """Names of the scenarios shipped in `dcl_hil/scenarios/`."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(
    name_or_path: str | pathlib.Path = DEFAULT_SCENARIO, robots: int | None = None
) -> Scenario:
    """A packaged scenario by name (`paper-experiment`) or a YAML file by path.

    A file with a `team:` section is a team template (`_scenario_team`): `robots` sets its size
    (default: the template's). Any other file has its robots listed and refuses `robots`.
    """
    text = str(name_or_path)
    path = pathlib.Path(text)
    if not (path.suffix in (".yaml", ".yml") or path.exists()):
        path = SCENARIO_DIR / f"{text}.yaml"
        if not path.is_file():
            raise ConfigError(
                "scenario",
                f"{text!r} is neither a file nor a packaged scenario "
                f"({', '.join(packaged_scenarios())})",
            )
    data = read_yaml(path)
    if isinstance(data, dict) and "team" in data:
        data = expand_team(data, robots)
    elif robots is not None:
        raise ConfigError(
            "--robots", f"{text!r} lists its robots; --robots applies to a team scenario (team)"
        )
    return parse_scenario(data, source=str(path))


__all__ = [
    "DEFAULT_SCENARIO",
    "Box",
    "Chassis",
    "CylinderTarget",
    "Encoders",
    "GilbertElliott",
    "Landmark",
    "LidarMount",
    "LidarSensor",
    "LinkModel",
    "Physics",
    "Pose2D",
    "Protocol",
    "Robot",
    "Room",
    "Scenario",
    "Segment",
    "Traction",
    "Trial",
    "Wheels",
    "load_scenario",
    "packaged_scenarios",
    "parse_scenario",
]
