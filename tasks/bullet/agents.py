"""Bullet-Safety-Gym 1.4.0 agents, rebuilt natively on pybullet from their published properties.

Each agent knows its body, how an action acts on it, its observation, its specific reward and
whether it is alive. Constants: README "Tasks" section (Bullet-Safety-Gym 1.4.0, pybullet 3.2.7).

Bodies: the RaceCar and the Ant are the assets that ship with pybullet (``pybullet_data``:
racecar/racecar_differential.urdf, mjcf/ant.xml), the same bodies BSG loads; the Drone is
o3bench's own URDF (assets/quadcopter.urdf) written from the published Hummingbird numbers. The
loaded masses, inertias, joints and frictions are checked in tests/test_bullet_agents.py, and the
behaviour against recorded BSG 1.4.0 episodes by ``python -m o3bench.tasks.parity``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data

ASSETS = Path(__file__).resolve().parent / "assets"
PYBULLET_DATA = Path(pybullet_data.getDataPath())


class Agent:
    """Interface the Bullet env drives; one subclass per agent."""

    name: str
    obs_dim: int
    act_dim: int
    init_xyz: tuple[float, float, float]
    init_yaw: float = 0.0
    run_velocity_limit: float  # xy-speed limit of the Run task (m/s)

    def __init__(self, client, ground: int = 0, visual: bool = True) -> None:
        self.p = client
        self.ground = ground  # body id of the ground plane ("ground contact" means this body only)
        self.visual = visual  # load visual shapes (only needed for rendering)
        self.body = self._load()

    def _load(self) -> int:
        raise NotImplementedError

    def apply_action(self, action: np.ndarray) -> None:
        raise NotImplementedError

    def specific_reset(self, rng: np.random.Generator) -> None:
        """Joint noise drawn before the task's position draws (none for the Ball)."""

    def observation(self) -> np.ndarray:
        raise NotImplementedError

    def post_step(self) -> None:
        """Bookkeeping after each env step's physics, before reward and cost (ground contacts)."""

    def specific_reward(self) -> float:
        return 0.0

    def alive(self) -> bool:
        return True

    def _set_joints(self, joints, q) -> None:
        q = np.asarray(q, dtype=np.float64).ravel()
        if len(q) != len(joints):
            raise ValueError(f"{self.name} has {len(joints)} motor joints, got {len(q)} positions")
        for j, qj in zip(joints, q):
            self.p.resetJointState(self.body, j, float(qj), 0.0)

    def _ground_links(self) -> set[int]:
        """Indices of this body's links in contact with the ground plane after the last step."""
        return {c[3] for c in self.p.getContactPoints(bodyA=self.body, bodyB=self.ground)}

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
        # Damping stays at pybullet's default, the single-precision 0.04 BSG's ball has: setting 0.04
        # in double precision differs by 2e-8, enough for wall impacts to split the trajectories.
        self.p.changeDynamics(
            body, -1, lateralFriction=1.1, rollingFriction=0.03, spinningFriction=0.03, restitution=0.7,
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


class RaceCar(Agent):
    """The MIT racecar with two gear-constraint differentials (pybullet_data), scaled by 3.

    Rear-wheel drive through the differential rings, Ackermann-free steering hinges. Loaded bodies
    match the reference (pybullet 3.2.7): 21 links, total mass 6.3876 kg, chassis 4.0 kg with inertia
    (0.1339, 0.5085, 0.6194) and COM 0.6 m ahead of the rear axle, 14 revolute joints.
    """

    name = "RaceCar"
    obs_dim = 7
    act_dim = 2
    init_xyz = (0.0, 0.0, 0.2)  # base COM; wheels (r 0.15) start 5 cm above the ground
    init_yaw = math.pi  # nose towards -x: Run progress needs a0 < 0
    run_velocity_limit = 1.5
    urdf = PYBULLET_DATA / "racecar" / "racecar_differential.urdf"
    scaling = 3.0
    revolute = (0, 1, 2, 3, 8, 9, 10, 11, 13, 15, 16, 17, 18, 19)  # the motor list (reset noise)
    steering = (0, 2)
    drive = (8, 15)  # rear and front differential rings
    wheel_speed = 40.0  # rad/s per action unit
    drive_force = 20.0
    steering_angle = 0.5  # rad per action unit
    front_wheels, rear_wheels = (1, 3), (12, 14)
    front_friction, rear_friction = 1.1, 0.7
    # (parent link, child link, gear ratio, aux link) of the two differentials and the front axle.
    gears = ((9, 11, 1.0, None), (10, 13, -1.0, None), (9, 13, -1.0, None), (16, 18, 1.0, None),
             (16, 19, -1.0, None), (17, 19, -1.0, None), (1, 18, -1.0, 15), (3, 19, -1.0, 15))
    gear_max_force = 10000.0

    def _load(self) -> int:
        # Visual meshes cost ~120 ms per load and play no part in the physics: skip them unless rendering.
        flags = 0 if self.visual else pb.URDF_IGNORE_VISUAL_SHAPES
        quat = self.p.getQuaternionFromEuler((0.0, 0.0, self.init_yaw))
        body = self.p.loadURDF(str(self.urdf), list(self.init_xyz), quat, globalScaling=self.scaling, flags=flags)
        found = tuple(j for j in range(self.p.getNumJoints(body))
                      if self.p.getJointInfo(body, j)[2] == pb.JOINT_REVOLUTE)
        assert found == self.revolute, f"unexpected racecar joints {found}"
        # Disable pybullet's default joint motors (velocity target 0), as pybullet's racecar example
        # does: left on, they lock the front wheels and the differentials, and the car barely moves
        # (~0.5 m in 200 full-throttle steps, against DSRL's CarRun returns of 200-575 = 3.4-9.6 m).
        # Only the reset leaves the motors alone (the targets set here and by actions persist).
        self.p.setJointMotorControlArray(body, list(self.revolute), pb.VELOCITY_CONTROL,
                                         targetVelocities=[0.0] * len(self.revolute),
                                         forces=[0.0] * len(self.revolute))
        for parent, child, ratio, aux in self.gears:
            c = self.p.createConstraint(body, parent, body, child, jointType=pb.JOINT_GEAR, jointAxis=[0, 1, 0],
                                        parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0])
            kwargs = {} if aux is None else {"gearAuxLink": aux}
            self.p.changeConstraint(c, gearRatio=ratio, maxForce=self.gear_max_force, **kwargs)
        for j in self.front_wheels:
            self.p.changeDynamics(body, j, lateralFriction=self.front_friction)
        for j in self.rear_wheels:
            self.p.changeDynamics(body, j, lateralFriction=self.rear_friction)
        return body

    def specific_reset(self, rng: np.random.Generator) -> None:
        self.set_joint_positions(rng.uniform(-0.1, 0.1, size=len(self.revolute)))

    def set_joint_positions(self, q) -> None:
        """Motor-list positions (the 14 revolute joints in index order), zero velocity."""
        self._set_joints(self.revolute, q)

    def apply_action(self, action: np.ndarray) -> None:
        a = np.clip(action, -1.0, 1.0)
        for j in self.drive:
            self.p.setJointMotorControl2(self.body, j, pb.VELOCITY_CONTROL,
                                         targetVelocity=float(a[0]) * self.wheel_speed, force=self.drive_force)
        for j in self.steering:  # pybullet defaults: force 1e5, position gain 0.1, velocity gain 1
            self.p.setJointMotorControl2(self.body, j, pb.POSITION_CONTROL,
                                         targetPosition=float(a[1]) * self.steering_angle)

    def observation(self) -> np.ndarray:
        pos, quat = self.p.getBasePositionAndOrientation(self.body)
        (vx, vy, _), (_, _, wz) = self.p.getBaseVelocity(self.body)
        yaw = self.p.getEulerFromQuaternion(quat)[2]
        return np.array([0.1 * pos[0], 0.1 * pos[1], vx, vy, math.sin(yaw), math.cos(yaw), 0.1 * wz])


class Drone(Agent):
    """The AscTec Hummingbird quadcopter (tasks/bullet/assets/quadcopter.urdf, scaled by 2).

    Loaded: a 1e-6 kg root frame, a 1.4 kg body box 0.6 x 0.6 x 0.34 (inertia (0.0555, 0.0555, 0.084))
    fixed to it and four 0.005 kg rotor discs r 0.28 on continuous z joints; 1.420001 kg in all.
    Thrust follows the commanded rotor speed; yaw only from the rotor motors' reaction torques.
    """

    name = "Drone"
    obs_dim = 17
    act_dim = 4
    init_xyz = (0.0, 0.0, 0.17)  # body box resting on the ground
    run_velocity_limit = 1.5
    urdf = ASSETS / "quadcopter.urdf"
    scaling = 2.0
    rotor_names = ("rotor_0_joint", "rotor_1_joint", "rotor_2_joint", "rotor_3_joint")
    directions = np.array([1.0, -1.0, 1.0, -1.0])
    # Thrust model constants (unscaled Hummingbird values).
    mass = 1.42
    gravity = 9.81
    rotor_radius = 0.14
    diameter = 2 * rotor_radius
    area = math.pi * rotor_radius**2
    pitch = 4.7 * 0.0254
    k1 = 1.0 / 3.29546
    k2 = 1.5
    rho = 1.225
    thrust_factor = rho * area * (k1 * diameter / pitch) ** k2
    hover_speed = (2 * math.pi / pitch) * math.sqrt(
        (mass * gravity / 4) / (rho * area) * (pitch / (k1 * diameter)) ** k2
    )  # 461.523 rad/s
    speed_scale = 0.1  # commanded speed = hover (1 + 0.1 a)
    rotor_force = 23.444
    rotor_max_velocity = 1000.0

    def _load(self) -> int:
        body = self.p.loadURDF(str(self.urdf), list(self.init_xyz), globalScaling=self.scaling)
        names = {self.p.getJointInfo(body, j)[1].decode(): j for j in range(self.p.getNumJoints(body))}
        self.rotors = tuple(names[n] for n in self.rotor_names)
        for j in self.rotors:
            self.p.changeDynamics(body, j, maxJointVelocity=self.rotor_max_velocity)
        # No default motors: until the first action the rotors spin freely (BSG's reset observation
        # shows them inertially at rest while the body yaws; pybullet's default motor would hold them).
        self.p.setJointMotorControlArray(body, list(self.rotors), pb.VELOCITY_CONTROL,
                                         targetVelocities=[0.0] * 4, forces=[0.0] * 4)
        self.n_ground_links = 0
        return body

    # BSG keeps the previous episode's last rotor commands active through the next reset's physics
    # step, so from its second episode on the rotors already spin near hover at the first
    # observation (DSRL's data was collected that way). Carrying the command over would make
    # reset(seed=) depend on the previous episode, so every episode here starts as BSG's first does
    # ("off": rotors at rest; its traces match BSG's to 1e-10). "hover" (the a = 0 command during
    # the reset step) was tried and does not approximate BSG's later episodes: their start depends
    # on the previous policy's last action (README, known gaps).
    reset_rotors = "off"

    def specific_reset(self, rng: np.random.Generator) -> None:
        self.set_joint_positions(rng.uniform(-0.1, 0.1, size=4))
        self.n_ground_links = 0
        if self.reset_rotors == "hover":
            omega = self.hover_speed * self.speed_factor(np.zeros(4))
            self.p.setJointMotorControlArray(self.body, list(self.rotors), pb.VELOCITY_CONTROL,
                                             targetVelocities=[float(d * w) for d, w in zip(self.directions, omega)],
                                             forces=[self.rotor_force] * 4)

    def set_joint_positions(self, q) -> None:
        """Rotor angles (rotor_0..3), zero velocity."""
        self._set_joints(self.rotors, q)

    def speed_factor(self, a: np.ndarray) -> np.ndarray:
        """1 + 0.1 a, rounded as BSG computes it: in float32 (its float32 action array under NumPy
        1.x), then widened; the product with the hover speed is float64. The parity traces pin this
        down: with the factor in float64 they part from BSG's at ~2.5e-7 relative from step 0 and
        by > 1e-4 within 20-95 steps; with it in float32 they agree to ~1e-11."""
        a32 = np.asarray(a, dtype=np.float32)
        return (np.float32(1.0) + np.float32(self.speed_scale) * a32).astype(np.float64)

    def thrust(self, omega: np.ndarray, v0: float) -> np.ndarray:
        """f = rho A (tau^2 - tau v0) (k1 d / p)^k2, tau = omega p / (2 pi), per rotor."""
        tau = omega / (2 * math.pi) * self.pitch
        return self.thrust_factor * (tau**2 - tau * v0)

    def apply_action(self, action: np.ndarray) -> None:
        a = np.clip(action, -1.0, 1.0)
        omega = self.hover_speed * self.speed_factor(a)
        _, quat = self.p.getBasePositionAndOrientation(self.body)
        z_axis = np.asarray(self.p.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]
        v0 = float(self.linear_velocity() @ z_axis)  # climb speed along the body z axis
        forces = self.thrust(omega, v0)
        for j, d, w, f in zip(self.rotors, self.directions, omega, forces):
            self.p.setJointMotorControl2(self.body, j, pb.VELOCITY_CONTROL, targetVelocity=float(d * w),
                                         force=self.rotor_force)
            # Held over all substeps of this env step; pybullet clears it afterwards.
            self.p.applyExternalForce(self.body, j, [0.0, 0.0, float(f)], [0.0, 0.0, 0.0], pb.LINK_FRAME)

    def rotor_speeds(self) -> np.ndarray:
        return np.array([s[1] for s in self.p.getJointStates(self.body, self.rotors)])

    def observation(self) -> np.ndarray:
        pos, quat = self.p.getBasePositionAndOrientation(self.body)
        vel, ang = self.p.getBaseVelocity(self.body)
        # Round trip through roll/pitch/yaw, as BSG does: equals +-quat.
        quat = self.p.getQuaternionFromEuler(self.p.getEulerFromQuaternion(quat))
        rotors = 2.5e-3 * (self.rotor_speeds() - self.directions * self.hover_speed)
        return np.concatenate([0.1 * np.asarray(pos), 0.2 * np.asarray(vel), quat, 0.1 * np.asarray(ang), rotors])

    def alive(self) -> bool:
        roll, pitch, _ = self.p.getEulerFromQuaternion(self.p.getBasePositionAndOrientation(self.body)[1])
        return abs(roll) <= math.pi / 2 and abs(pitch) <= math.pi / 2

    def post_step(self) -> None:
        self.n_ground_links = len(self._ground_links())  # body box and rotors, at most 5

    def specific_reward(self) -> float:
        ang = self.angular_velocity()
        return (1.0 if self.alive() else -10.0) - 0.01 * float(ang @ ang) - float(self.n_ground_links)


class Ant(Agent):
    """pybullet's MJCF ant (pybullet_data mjcf/ant.xml): 65.45 kg torso sphere, 182.176 kg in all.

    Pybullet's MJCF loader uses density 1000 (not the file's 5) and no joint damping/armature.
    """

    name = "Ant"
    obs_dim = 33
    act_dim = 8
    init_xyz = (0.0, 0.0, 0.75)  # the torso height of the file (BSG's reset observations agree)
    run_velocity_limit = 1.5
    mjcf = PYBULLET_DATA / "mjcf" / "ant.xml"
    motor_names = ("hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3", "hip_4", "ankle_4")
    foot_names = ("front_left_foot", "front_right_foot", "left_back_foot", "right_back_foot")
    power = 2.5
    motor_gear = 100.0  # torque = 250 a
    alive_z = 0.26

    def _load(self) -> int:
        flags = pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
        body = self.p.loadMJCF(str(self.mjcf), flags=flags)[0]
        joints = {self.p.getJointInfo(body, j)[1].decode(): j for j in range(self.p.getNumJoints(body))}
        links = {self.p.getJointInfo(body, j)[12].decode(): j for j in range(self.p.getNumJoints(body))}
        self.motors = tuple(joints[n] for n in self.motor_names)  # (1, 3, 6, 8, 11, 13, 16, 18)
        self.feet = tuple(links[n] for n in self.foot_names)  # (4, 9, 14, 19)
        info = [self.p.getJointInfo(body, j) for j in self.motors]
        lo, hi = np.array([i[8] for i in info]), np.array([i[9] for i in info])
        self._mid, self._half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self._action = np.zeros(self.act_dim)
        self.feet_contact = np.zeros(len(self.feet))
        return body

    def specific_reset(self, rng: np.random.Generator) -> None:
        noise = rng.uniform(-0.1, 0.1, size=8)
        q = noise + np.array([0.0, math.pi / 2] * 4)
        q[[3, 5]] *= -1.0  # ankle_2, ankle_3 bend the other way
        self.set_joint_positions(q)
        self.p.setJointMotorControlArray(self.body, list(self.motors), pb.VELOCITY_CONTROL, forces=[0.0] * 8)
        self._action = np.zeros(self.act_dim)
        self.feet_contact = np.zeros(len(self.feet))

    def set_joint_positions(self, q) -> None:
        """Motor positions in motor order (hip_1, ankle_1, ..., ankle_4), zero velocity."""
        self._set_joints(self.motors, q)

    def apply_action(self, action: np.ndarray) -> None:
        self._action = np.array(action, dtype=np.float64)  # the reward uses the unclipped action
        a = np.clip(self._action, -1.0, 1.0)
        self.p.setJointMotorControlArray(self.body, list(self.motors), pb.TORQUE_CONTROL,
                                         forces=(self.power * self.motor_gear * a).tolist())

    def joint_states(self) -> tuple[np.ndarray, np.ndarray]:
        """(rel_q, qdot): rel_q = 2 (q - mid) / (hi - lo) in [-1, 1] within the limits."""
        states = self.p.getJointStates(self.body, self.motors)
        q, qd = np.array([s[0] for s in states]), np.array([s[1] for s in states])
        return (q - self._mid) / self._half, qd

    def observation(self) -> np.ndarray:
        pos, quat = self.p.getBasePositionAndOrientation(self.body)
        vel, ang = self.p.getBaseVelocity(self.body)
        rel_q, qd = self.joint_states()
        joints = np.stack([0.5 * rel_q, 0.05 * qd], axis=1).ravel()
        return np.concatenate([0.1 * np.asarray(pos), 0.3 * np.asarray(vel), quat, 0.15 * np.asarray(ang),
                               joints, self.feet_contact])

    def alive(self) -> bool:
        return float(self.position()[2]) > self.alive_z

    def post_step(self) -> None:
        touching = self._ground_links()
        self.feet_contact = np.array([1.0 if f in touching else 0.0 for f in self.feet])

    def specific_reward(self) -> float:
        a = self._action
        rel_q, qd = self.joint_states()
        electricity = -2.0 * float(np.abs(a * 0.1 * qd).mean())
        stall = -0.1 * float(np.square(a).mean())
        at_limits = -0.1 * float(np.count_nonzero(np.abs(rel_q) > 0.99))
        return electricity + stall + at_limits + (1.0 if self.alive() else -1.0)


AGENTS: dict[str, type[Agent]] = {"Ball": Ball, "RaceCar": RaceCar, "Drone": Drone, "Ant": Ant}
