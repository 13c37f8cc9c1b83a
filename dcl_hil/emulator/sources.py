"""The world seen through the firmware mocks' source interfaces (`firmware_mocks.device`).

`LidarSource` is a `RangeSource`: each sample's ray leaves the lidar's optical centre as it was at
the physics step nearest to that sample's time (so a scan taken while driving carries the real
motion distortion of a spinning lidar), ignores the robot's own body, and reads the hit distance
plus N(0, σ_d). Its direction is the reported bearing plus the revolution's bearing error
(N(0, σ_φ), drawn once per revolution — detected at each wrap of the device angle — so a feature
extracted from one scan errs in bearing by σ_φ as the paper's hardware figure says, while the scan
itself keeps its shape) plus an optional independent per-beam jitter. Returns outside
[min_range, max_range] and random dropouts read 0 (no return).

The noise is a function of the sample's index (its rank among the samples this source was asked
for), not of how the samples are batched into calls: every noise kind has its own Generator,
pre-drawn in blocks of `NOISE_BLOCK` values, and sample i takes value i of its stream; the
revolution errors are a stream of their own, one value per wrap. So the mock may be serviced at
any rate (at least once per revolution) and the same samples read the same noise.

Approximation: the rays are cast against the other robots where they are at call time, not at
each sample's step (PyBullet holds one state). The mock measures the samples due since its last
call, so a ray is at most one service period old: on the bench (`lidar_service_hz`, 60 Hz) the
other robot has moved at most 1/60 s × 0.3 m/s = 5 mm since, well inside σ_d = 2 cm. The lidar's
own pose is exact per sample (the world keeps a pose history).

`EncoderSource` is a `WheelSource`: the unwrapped joint angles of the true wheels, linearly
interpolated between physics steps, plus the scenario's random slip (wheel rotation that did not
move the body, `Traction.slip_sigma`, drawn per encoder period). Diameter and track errors need no
code here: the world's wheels are built at their true sizes.

Noise comes from numpy Generators seeded from the trial seed, separate from physics, so changing a
noise setting never changes the physics sequence.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from dcl_hil.emulator.world import World, rotation_matrices
from dcl_hil.scenario import LidarSensor

NOISE_BLOCK = 4096  # noise values pre-drawn at once per stream (≈ 0.5 s of Sensitivity samples)
QUALITY_HIT = 47  # reported quality (0..63) of a valid return; 0 marks no return
CAST_MARGIN = 0.5  # rays run this far past max_range so a return just beyond it reads as such [m]


class LidarSource:
    """Ranges along lidar rays from robot `robot`'s RPLIDAR mount."""

    def __init__(
        self, world: World, robot: str, sensor: LidarSensor, rng: np.random.Generator
    ) -> None:
        config = world.scenario.robot(robot)
        if config.lidar is None:
            raise ValueError(f"robot {robot!r} has no lidar in the scenario")
        self.world, self.robot, self.sensor, self.rng = world, robot, sensor, rng
        m = config.lidar
        # Mount position relative to base_link (base_link is at axle height above the floor).
        self._mount = np.array([m.x, m.y, m.z - world.robots[robot].axle_height])
        self._mount_yaw = m.yaw
        self._group = world.robots[robot].group
        self._scan_sigma = math.radians(sensor.angle_sigma_deg)
        self._beam_sigma = math.radians(sensor.beam_angle_sigma_deg)
        rev, beam, rng_range, drop = rng.spawn(4)  # one stream per noise kind: batching-free
        self._rev_rng = rev
        self._rev_offset = rev.normal(0.0, self._scan_sigma) if self._scan_sigma > 0 else 0.0
        self._beam_noise = _Stream(lambda n: beam.normal(0.0, self._beam_sigma, n))
        self._range_noise = _Stream(lambda n: rng_range.normal(0.0, sensor.range_sigma, n))
        self._dropout_draw = _Stream(drop.random)
        self._last_angle: float | None = None

    def ranges(self, t: np.ndarray, angle_cw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        angle_cw = np.asarray(angle_cw, float)
        n = len(t)
        if n == 0:
            return np.zeros(0), np.zeros(0, np.int64)
        # One pose per physics step the samples fall in (a call spans one to a few steps): the
        # step nearest each sample, clamped to the kept history, as an offset into the span.
        world = self.world
        k = np.rint(t / world.dt)
        lo, hi = world.kept_steps()
        first, last = int(k.min()), int(k.max())
        if first < lo or last > hi:
            k = np.clip(k, lo, hi)
            first, last = min(max(first, lo), hi), min(max(last, lo), hi)
        which = (k - first).astype(np.intp)
        pos, quat = world.pose_span(self.robot, first, last)
        rot = rotation_matrices(quat)  # (k, 3, 3) base → world
        origin = (pos + rot @ self._mount)[which]
        bearing = self._mount_yaw - angle_cw  # device angles are clockwise (Slamtec)
        if self._scan_sigma > 0:
            bearing = bearing + self._revolution_offsets(angle_cw)
        if self._beam_sigma > 0:
            bearing = bearing + self._beam_noise.take(n)
        c, s = np.cos(bearing), np.sin(bearing)  # direction in base_link: (c, s, 0)
        r = rot[which]
        direction = r[:, :, 0] * c[:, None] + r[:, :, 1] * s[:, None]
        length = self.sensor.max_range + CAST_MARGIN
        fraction = self.world.cast(origin, origin + direction * length, self._group)
        hit = fraction < 1.0
        dist = fraction * length
        if self.sensor.range_sigma > 0:
            dist = dist + self._range_noise.take(n)
        valid = hit & (dist >= self.sensor.min_range) & (dist <= self.sensor.max_range)
        if self.sensor.dropout > 0:
            valid &= self._dropout_draw.take(n) >= self.sensor.dropout
        dist = np.where(valid, dist, 0.0)
        return dist, np.where(valid, QUALITY_HIT, 0)

    def _revolution_offsets(self, angle_cw: np.ndarray) -> np.ndarray | float:
        """The bearing error of each sample's revolution; a new one is drawn at every wrap (the
        usual batch, within one revolution: the current one, as a scalar)."""
        prev = angle_cw[0] if self._last_angle is None else self._last_angle
        self._last_angle = float(angle_cw[-1])
        back = angle_cw[1:] - angle_cw[:-1] < -math.pi  # (np.diff)
        wrapped = angle_cw[0] - prev < -math.pi
        if not (wrapped or back.any()):
            return self._rev_offset
        wraps = np.cumsum(np.concatenate([[wrapped], back]))
        fresh = self._rev_rng.normal(0.0, self._scan_sigma, int(wraps[-1]))
        offsets = np.concatenate([[self._rev_offset], fresh])
        self._rev_offset = float(offsets[-1])
        return offsets[wraps]


class _Stream:
    """Values of one noise stream consumed in order: value i goes to the i-th sample asked for."""

    def __init__(self, draw: Callable[[int], np.ndarray]) -> None:
        self._draw = draw
        self._buf = np.zeros(0)
        self._pos = 0

    def take(self, n: int) -> np.ndarray:
        end = self._pos + n
        if end > len(self._buf):
            rest = self._buf[self._pos :]
            blocks = -(-(n - len(rest)) // NOISE_BLOCK)
            self._buf = np.concatenate([rest, self._draw(blocks * NOISE_BLOCK)])
            self._pos, end = 0, n
        out = self._buf[self._pos : end]
        self._pos = end
        return out


class EncoderSource:
    """Counted wheel angles of robot `robot`: true joint angles plus random slip.

    Counting is lazy: the steps since the last count are counted together (vectorized, the same
    float operations in the same order as one step at a time, so the same values) when an
    encoder asks, or when half of the world's history has passed unasked.
    """

    def __init__(self, world: World, robot: str, rng: np.random.Generator) -> None:
        config = world.scenario.robot(robot)
        self.world, self.robot, self.rng = world, robot, rng
        self._sigma = config.traction.slip_sigma
        self._period = max(1, round(world.scenario.physics.rate_hz / config.encoders.rate_hz))
        n = world.history_steps
        self._counted = np.zeros((n, 2))
        self._last = np.array(world.robots[robot].wheel_angles())  # joint angles at _done
        self._sum = self._last.copy()  # counted angles at _done
        self._counted[world.steps % n] = self._sum
        self._gain = np.ones(2)  # slip gain of the encoder period _done is in
        self._done = world.steps  # the last step counted
        world.add_listener(self._on_step, every=n // 2)  # before the history forgets a step

    def _on_step(self, step: int) -> None:
        self._count()

    def _count(self) -> None:
        """Count every step since the last one counted: joint-angle increments times the gain
        of their encoder period (a new gain is drawn at the first step of each period)."""
        end, done = self.world.steps, self._done
        if end == done:
            return
        q = np.concatenate([self._last[None, :], self.world.wheel_span(self.robot, done + 1, end)])
        inc = np.subtract(q[1:], q[:-1])
        if self._sigma > 0:  # (without slip every gain is 1.0, and x * 1.0 is x)
            p = self._period
            first_new = done + 1 + (1 % p - (done + 1)) % p  # first step of the next period
            if first_new <= end:
                fresh = self.rng.normal(0.0, self._sigma, 2 * ((end - first_new) // p + 1))
                gains = np.concatenate([self._gain[None, :], (1.0 + fresh).reshape(-1, 2)])
                # step s takes gain (s - first_new) // p + 1 from first_new on, the old one before
                inc *= gains[np.arange(done + 1 - first_new + p, end + 1 - first_new + p) // p]
                self._gain = gains[-1]
            else:
                inc *= self._gain
        sums = np.cumsum(np.concatenate([self._sum[None, :], inc]), axis=0)
        n = len(self._counted)
        a, b = (done + 1) % n, end % n
        if a <= b:
            self._counted[a : b + 1] = sums[1:]
        else:
            self._counted[a:] = sums[1 : n - a + 1]
            self._counted[: b + 1] = sums[n - a + 1 :]
        self._sum, self._last = sums[-1], q[-1].copy()
        self._done = end

    def wheel_angles(self, t: float) -> tuple[float, float]:
        self._count()
        world = self.world
        k = t / world.dt
        lo, hi = max(0, world.steps - world.history_steps + 1), world.steps  # `kept_steps`
        k0 = min(max(math.floor(k), lo), hi)
        k1 = min(max(math.floor(k) + 1, lo), hi)
        n = len(self._counted)
        (a0, a1), (b0, b1) = self._counted[k0 % n].tolist(), self._counted[k1 % n].tolist()
        f = min(max(k - k0, 0.0), 1.0) if k1 > k0 else 0.0
        return a0 + (b0 - a0) * f, a1 + (b1 - a1) * f
