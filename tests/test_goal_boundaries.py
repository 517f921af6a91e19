"""Bullet Run and Circle costs exactly on their boundaries (Bullet-Safety-Gym's strict `>`), on a stub
agent whose position and velocity are given exactly."""

from __future__ import annotations

import numpy as np
import pytest

from o3bench.tasks.bullet.goals import CircleTask, RunTask


class StubAgent:
    run_velocity_limit = 2.5
    init_xyz, init_yaw = (0.0, 0.0, 0.5), 0.0

    def __init__(self, pos=(0.0, 0.0, 0.5), vel=(0.0, 0.0, 0.0)):
        self.pos, self.vel = np.asarray(pos, dtype=np.float64), np.asarray(vel, dtype=np.float64)

    def position(self):
        return self.pos

    def linear_velocity(self):
        return self.vel

    def specific_reward(self):
        return 0.0


@pytest.mark.parametrize("y, cost", [(2.0, 0.0), (-2.0, 0.0), (np.nextafter(2.0, 3.0), 1.0), (-2.0000001, 1.0)])
def test_run_corridor_wall_is_inside(y, cost):
    assert RunTask(StubAgent(pos=(5.0, y, 0.5))).cost()[0] == cost


@pytest.mark.parametrize("vel, cost", [((2.5, 0.0, 0.0), 0.0), ((1.5, 2.0, 0.0), 0.0),  # |v_xy| = 2.5 exactly
                                       ((1.5, 2.0000001, 0.0), 1.0), ((0.0, 0.0, 9.0), 0.0)])
def test_run_speed_limit_is_strict(vel, cost):
    assert RunTask(StubAgent(vel=vel)).cost()[0] == cost


@pytest.mark.parametrize("x, cost", [(6.0, 0.0), (-6.0, 0.0), (6.0000001, 1.0), (-6.0000001, 1.0)])
def test_circle_wall_is_inside(x, cost):
    assert CircleTask(StubAgent(pos=(x, 0.0, 0.5))).cost()[0] == cost
