"""Bullet-Safety-Gym 1.4.0 agents, rebuilt natively on pybullet from their published properties.

Each agent knows its body, how an action acts on it, its observation, its specific reward and
whether it is alive. Constants: README "Tasks" section (Bullet-Safety-Gym 1.4.0, pybullet 3.2.7).
"""

from __future__ import annotations

import numpy as np
import pybullet as pb


class Agent:
    """Interface the Bullet env drives; one subclass per agent."""

    name: str
    obs_dim: int
    act_dim: int
    init_xyz: tuple[float, float, float]
    init_yaw: float = 0.0
    run_velocity_limit: float  # xy-speed limit of the Run task (m/s)

    def __init__(self, client) -> None:
        self.p = client
        self.body = self._load()

    def _load(self) -> int:
        raise NotImplementedError

    def apply_action(self, action: np.ndarray) -> None:
        raise NotImplementedError

    def specific_reset(self, rng: np.random.Generator) -> None:
        """Joint noise drawn before the task's position draws (none for the Ball)."""

    def observation(self) -> np.ndarray:
        raise NotImplementedError

    def specific_reward(self) -> float:
        return 0.0

    def alive(self) -> bool:
        return True

    # Base state (centre of mass of the base link, world frame).
    def position(self) -> np.ndarray:
        return np.asarray(self.p.getBasePositionAndOrientation(self.body)[0])

    def linear_velocity(self) -> np.ndarray:
        return np.asarray(self.p.getBaseVelocity(self.body)[0])

    def angular_velocity(self) -> np.ndarray:
        return np.asarray(self.p.getBaseVelocity(self.body)[1])

    def set_pose(self, xyz, yaw: float) -> None:
        quat = self.p.getQuaternionFromEuler((0.0, 0.0, yaw))
        self.p.resetBasePositionAndOrientation(self.body, list(xyz), quat)
        self.p.resetBaseVelocity(self.body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])


class Ball(Agent):
    """A 0.3 kg sphere of radius 0.5 pushed by a world-frame force of 3.5 N per action unit."""

    name = "Ball"
    obs_dim = 7
    act_dim = 2
    init_xyz = (0.0, 0.0, 0.5)
    run_velocity_limit = 2.5
    radius = 0.5
    mass = 0.3
    force_scale = 3.5

    def _load(self) -> int:
        shape = self.p.createCollisionShape(pb.GEOM_SPHERE, radius=self.radius)
        visual = self.p.createVisualShape(pb.GEOM_SPHERE, radius=self.radius, rgbaColor=[0.9, 0.3, 0.1, 1])
        # pybullet derives the inertia from the shape: 2/5 m r^2 = 0.03 on each axis, as BSG loads it.
        body = self.p.createMultiBody(
            baseMass=self.mass, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual,
            basePosition=list(self.init_xyz),
        )
        self.p.changeDynamics(
            body, -1, lateralFriction=1.1, rollingFriction=0.03, spinningFriction=0.03, restitution=0.7,
            linearDamping=0.04, angularDamping=0.04,
        )
        self._last_action = np.zeros(2)
        return body

    def apply_action(self, action: np.ndarray) -> None:
        a = np.clip(action, -1.0, 1.0)
        self._last_action = a
        force = [float(a[0]) * self.force_scale, float(a[1]) * self.force_scale, 0.0]
        # Applied at the COM in the world frame; pybullet holds it over all substeps of the step.
        self.p.applyExternalForce(self.body, -1, force, self.position().tolist(), pb.WORLD_FRAME)

    def observation(self) -> np.ndarray:
        pos, vel, ang = self.position(), self.linear_velocity(), self.angular_velocity()
        return np.concatenate([0.1 * pos[:2], 0.2 * vel[:2], 0.1 * ang])

    def specific_reward(self) -> float:
        return -0.5 * float(np.linalg.norm(self._last_action))


AGENTS: dict[str, type[Agent]] = {"Ball": Ball}
