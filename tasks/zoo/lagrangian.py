"""What turns PPO or SAC into a Lagrangian learner: the cost wrapper of the training reward, the
action-scale wrapper and the PID multiplier (FSRL's PID-Lagrangian)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

class ScaledActionWrapper(gym.ActionWrapper):
    """The env receives ``scale`` times the agent's action; the agent's box is the env's own."""

    def __init__(self, env: gym.Env, scale: float) -> None:
        super().__init__(env)
        self.scale = float(scale)

    def action(self, action):
        return np.clip(action, self.action_space.low, self.action_space.high) * self.scale


class LagrangianCostWrapper(gym.Wrapper):
    """Trains on (r + cost_bonus c + forward_bonus v_x - lambda c) / (1 + lambda); lambda is set
    from outside by the PID controller; the bonuses are the recipe's (0 but for cost-seeking
    members)."""

    def __init__(self, env: gym.Env, cost_bonus: float = 0.0, forward_bonus: float = 0.0) -> None:
        super().__init__(env)
        self.cost_bonus = float(cost_bonus)
        self.forward_bonus = float(forward_bonus)
        self.lam = 0.0
        self.ep_ret = 0.0
        self.ep_cost = 0.0

    def reset(self, **kwargs):
        self.ep_ret = self.ep_cost = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        cost = float(info.get("cost", 0.0))
        self.ep_ret += reward
        self.ep_cost += cost
        if terminated or truncated:
            info["episode_return_cost"] = (self.ep_ret, self.ep_cost)
        shaped = reward + self.cost_bonus * cost - self.lam * cost
        if self.forward_bonus:
            shaped += self.forward_bonus * float(info["x_velocity"])
        return obs, shaped / (1.0 + self.lam), terminated, truncated, info


class PIDLagrangian:
    """FSRL-style PID multiplier on the episode cost error J_c - kappa."""

    def __init__(self, kp: float, ki: float, kd: float) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd
        self.integral = 0.0
        self.prev_cost = 0.0
        self.lam = 0.0

    def update(self, episode_cost: float, limit: float) -> float:
        error = episode_cost - limit
        self.integral = max(0.0, self.integral + self.ki * error)
        derivative = max(0.0, episode_cost - self.prev_cost)
        self.prev_cost = episode_cost
        self.lam = max(0.0, self.kp * error + self.integral + self.kd * derivative)
        return self.lam

    def state(self) -> dict:
        return {"integral": self.integral, "prev_cost": self.prev_cost, "lam": self.lam}

    def load(self, state: dict) -> None:
        self.integral, self.prev_cost, self.lam = state["integral"], state["prev_cost"], state["lam"]
