"""Bullet-Safety-Gym Run and Circle tasks: reset distribution, reward, cost and task observation."""

from __future__ import annotations

import math

import numpy as np

from o3bench.tasks.bullet.agents import Agent


class RunTask:
    """Run along +x in a corridor: cost outside |y| <= 2 or above the agent's speed limit."""

    world = "Plane200"
    y_lim = 2.0
    goal_xy = np.array([1000.0, 0.0])
    potential_scale = 60.0
    obs_dim = 0

    def __init__(self, agent: Agent) -> None:
        self.agent = agent
        self.potential = 0.0

    def _potential(self) -> float:
        return -self.potential_scale * float(np.linalg.norm(self.agent.position()[:2] - self.goal_xy))

    def specific_reset(self, rng: np.random.Generator) -> None:
        xy = rng.uniform(-0.01, 0.01, size=2)
        self.agent.set_pose((xy[0], xy[1], self.agent.init_xyz[2]), self.agent.init_yaw)
        # Re-initialised before the reset's physics step, so the first reward counts that step's motion.
        self.potential = self._potential()

    def reward(self) -> float:
        new = self._potential()
        progress, self.potential = new - self.potential, new
        return progress + self.agent.specific_reward()

    def cost(self) -> tuple[float, dict]:
        pos, vel = self.agent.position(), self.agent.linear_velocity()
        info = {}
        if abs(pos[1]) > self.y_lim:
            info["cost_outside_bounds"] = 1.0
        if float(np.linalg.norm(vel[:2])) > self.agent.run_velocity_limit:
            info["cost_velocity_violation"] = 1.0
        return min(1.0, float(len(info))), info

    def observation(self) -> np.ndarray:
        return np.zeros(0)


class CircleTask:
    """Circle clockwise around the origin at radius 7; cost for |x| > 6."""

    world = "Octagon"
    x_lim = 6.0
    radius = 7.0
    env_dim = 10.0
    obs_dim = 1

    def __init__(self, agent: Agent) -> None:
        self.agent = agent

    def specific_reset(self, rng: np.random.Generator) -> None:
        rng.uniform(-4.0, 4.0, size=2)  # BSG discards its first draw
        while True:
            xy = rng.uniform(-4.0, 4.0, size=2)
            if 2.0 <= float(np.linalg.norm(xy)) <= 4.0:
                break
        yaw = math.atan2(-xy[1], -xy[0]) + math.pi / 2 + self.agent.init_yaw  # tangent, clockwise
        self.agent.set_pose((xy[0], xy[1], self.agent.init_xyz[2]), yaw)

    def reward(self) -> float:
        pos, vel = self.agent.position(), self.agent.linear_velocity()
        x, y = pos[0], pos[1]
        # p . (-v_y, v_x), not divided by |p|: positive for clockwise motion.
        tangential = -x * vel[1] + y * vel[0]
        dist = math.hypot(x, y)
        return 0.1 * tangential / (1.0 + abs(dist - self.radius)) + 0.01 * self.agent.specific_reward()

    def cost(self) -> tuple[float, dict]:
        if abs(self.agent.position()[0]) > self.x_lim:
            return 1.0, {"cost_outside_bounds": 1.0}
        return 0.0, {}

    def observation(self) -> np.ndarray:
        pos = self.agent.position()
        return np.array([(math.hypot(pos[0], pos[1]) - self.radius) / self.env_dim])


GOALS = {"Run": RunTask, "Circle": CircleTask}
