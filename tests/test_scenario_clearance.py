"""The packaged experiment's trials, driven by the nodes, never touch a wall, post or partition.

The trials were generated with an ideal unicycle; the executed paths differ (MD49 ramps, wheel
errors, slip), and a robot pinned against an obstacle would turn every method's figures into a
measure of the collision. Contact distance = the chassis' half-diagonal (+ the post's radius).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dcl_hil.experiment.trial import record_trial
from dcl_hil.scenario import load_scenario

SCENARIO = load_scenario("paper-experiment")
MARGIN = 0.02  # m beyond contact


def _rect_distance(x, y, box) -> np.ndarray:
    dx = np.maximum(np.abs(x - box.x) - box.size_x / 2, 0.0)
    dy = np.maximum(np.abs(y - box.y) - box.size_y / 2, 0.0)
    return np.hypot(dx, dy)


@pytest.mark.parametrize("trial", range(len(SCENARIO.trials)))
def test_trial_keeps_clear_of_every_obstacle(trial):
    record = record_trial(SCENARIO, trial)
    room = SCENARIO.room
    for rid, robot in enumerate(SCENARIO.robots, start=1):
        reach = math.hypot(robot.chassis.length, robot.chassis.width) / 2
        t, x, y = record.truth[rid][:, 0], record.truth[rid][:, 1], record.truth[rid][:, 2]
        walls = np.minimum.reduce([x, room.width - x, y, room.length - y])
        assert walls.min() > reach + MARGIN, (trial, robot.name, "wall", t[walls.argmin()])
        for lm in SCENARIO.landmarks:
            d = np.hypot(x - lm.x, y - lm.y)
            assert d.min() > reach + lm.diameter / 2 + MARGIN, (trial, robot.name, lm.id)
        for box in room.obstacles:
            d = _rect_distance(x, y, box)
            assert d.min() > reach + MARGIN, (trial, robot.name, "obstacle", t[d.argmin()])
