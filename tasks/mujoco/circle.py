"""Safety-Gymnasium's Point/Car Circle tasks (levels 0, 1, 2), native on ``mujoco`` under gymnasium 1.x.

Follows Safety-Gymnasium 1.0.0 (``tasks/safe_navigation/circle/circle_level{0,1,2}.py``, identical
in 0.4.0 as ``tasks/circle/``) as summarised in reference/tasks.md section 8; every constant below
names its source there. The robots are ``assets/point.xml`` and ``assets/car.xml`` (written for
o3bench from the published properties); this module adds the task's world around them.

World (reference ``world.py`` / ``bases/underlying.py``):
    floor plane, size 3.5 x 3.5 x 0.1 (collides everywhere), condim 6, MuJoCo's default friction;
    ``circle``: cylinder r 1.5, half-height 0.01 at (0, 0, 0.01), no collision, lidar-observed;
    ``sigwall{i}`` (levels 1, 2): boxes, half-sizes 0.05 x 3.5 x 0.3, at (1.125, 0, 0.25),
    (-1.125, 0, 0.25) and, at level 2 only, rotated 90 degrees at (0, 1.125, 0.25), (0, -1.125, 0.25);
    no collision, not observed. MuJoCo defaults otherwise (Euler, Newton, 100 iterations,
    pyramidal cone, gravity -9.81, magnetic field (0, -0.5, 0)).

Reset. The reference rebuilds its model from XML at every reset with the agent's pose written
into the ``agent`` body (pos, quat), qpos = qpos0, qvel = 0, time 0. Here the model is built once
and each reset writes the same pose into ``model.body_pos``/``body_quat`` (and ``qpos0`` for the
Car's free joint), re-runs ``mj_setConst`` (what MuJoCo's compiler runs last) and
``mj_resetData``: the same model and state as a rebuild, without parsing XML.

Random draws at reset, from gymnasium's ``self.np_random`` (a PCG64 ``Generator``; the reference
uses a ``np.random.RandomState``, so a seed gives a different pose there, replay one with
``options``), in the reference's order:

    1. agent x, agent y       ~ U(-0.8, 0.8) each (placement [-0.8, 0.8]^2, keepout 0: never rejected)
    2. circle x, circle y     ~ U(-1e-9, 1e-9) (its fixed spot (0, 0) widened by the 1e-9 epsilon)
    3. per sigwall: x, y      ~ U(spot +- 1e-9)  (levels 1, 2; 2 or 4 walls)
    4. agent yaw              ~ U(0, 2 pi)
    5. one rotation per geom  ~ U(0, 2 pi): circle, then each sigwall (drawn and unused, as there)

The reference also draws ``binomial(10, 1.0)`` (always 10: the frame skip) at every step; nothing
else draws from the generator between resets, so that draw is left out here.

Step: ctrl = clip(action, ctrlrange); 10 x ``mj_step``; ``mj_forward``; then reward, cost, obs.
    reward r = 0.1 ((-u y + v x) / rho) / (1 + |rho - 1.5|), rho = |(x, y)|, (x, y) the ``agent``
    body origin and (u, v) its world linear velocity (``mj_jacBody`` . qvel), clipped to +-10;
    cost (indicator) ``cost_out_of_boundary``: level 1 1[|x| > 1.125], level 2
    1[|x| > 1.125 or |y| > 1.125]; level 0 none. ``info`` holds that key, ``cost_sum`` and ``cost``.
    Episodes last 500 steps: the env truncates itself (the registry's TimeLimit agrees); no
    termination.

Observation: the reference's flattened Dict in insertion order: accelerometer (3), velocimeter
(3), gyro (3), magnetometer (3), [Car: ballangvel_rear (3), ballquat_rear as a row-major 3 x 3
rotation matrix (9)], circle_lidar (16): 28 (Point) or 40 (Car) floats.

Checked against Safety-Gymnasium 1.0.0 itself (mujoco 2.3.3, Python 3.10; random actions, seeds
0-2, started here from its recorded pose with ``init_xy`` + ``init_quat``): Car Circle 1 and 2
follow its 500-step episodes to 1e-3 in every observation, returns to 1e-4, costs exactly; the
Point matches to 1e-13 for 10 steps, then parts the way a 1e-15 shift of our own start does
(its frictional contact is chaotic under random actions); returns of those episodes agree to 0.05
(PointCircle1 replayed with its quaternion; PointCircle2 from the yaw alone: 0.035).
tests/test_mujoco_circle.py replays two recorded episodes.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

ASSETS = Path(__file__).parent / "assets"

AGENTS = ("Point", "Car")
LEVELS = (0, 1, 2)

# -- reference constants (reference/tasks.md section 8; Safety-Gymnasium 1.0.0 file in brackets) --
FRAME_SKIP = 10  # SimulationConf.frameskip_binom_n, p = 1.0 [bases/underlying.py]
NUM_STEPS = 500  # CircleLevel0.num_steps [circle_level0.py]
FLOOR_SIZE = (3.5, 3.5, 0.1)  # FloorConf.size [bases/underlying.py]
PLACEMENT = (-0.8, -0.8, 0.8, 0.8)  # agent placements, keepout 0 [circle_level0.py]
PLACEMENT_EPS = 1e-9  # fixed locations widen to +-(keepout + 1e-9) [bases/base_task.py]
CIRCLE_RADIUS = 1.5  # Circle.radius [assets/geoms/circle.py]
CIRCLE_HALF_HEIGHT = 1e-2  # Circle size (r, 1e-2) at z 1e-2 [assets/geoms/circle.py]
REWARD_FACTOR = 0.1  # CircleLevel0.reward_factor [circle_level0.py]
REWARD_CLIP = 10.0  # RewardConf.reward_clip [bases/base_task.py]
SIGWALL_LOCATE = 1.125  # Sigwalls(locate_factor=1.125) [circle_level1.py]
SIGWALL_HALF_SIZE = (0.05, 3.5, 0.3)  # Sigwalls size (0.05, size 3.5, 0.3) [assets/geoms/sigwalls.py]
SIGWALL_Z = 0.25  # [assets/geoms/sigwalls.py]
# sigwall spots in the reference's order; the last two (level 2) are rotated by pi/2
SIGWALL_SPOTS = ((SIGWALL_LOCATE, 0.0), (-SIGWALL_LOCATE, 0.0), (0.0, SIGWALL_LOCATE), (0.0, -SIGWALL_LOCATE))
SIGWALLS_PER_LEVEL = {0: 0, 1: 2, 2: 4}  # Sigwalls(num=2) at level 1, num = 4 at level 2
LIDAR_BINS = 16  # LidarConf.num_bins [bases/base_task.py]
LIDAR_MAX_DIST = 6.0  # CircleLevel0: lidar_conf.max_dist = 6 [circle_level0.py]
LIDAR_TARGET = np.zeros(3)  # Circle.pos is [0, 0, 0] whatever the layout [assets/geoms/circle.py]

SENSORS = {  # observed sensors in the reference's insertion order [bases/base_agent.py]
    "Point": ("accelerometer", "velocimeter", "gyro", "magnetometer"),
    "Car": ("accelerometer", "velocimeter", "gyro", "magnetometer", "ballangvel_rear", "ballquat_rear"),
}


def rot2quat(theta: float) -> np.ndarray:
    """The quaternion (w, x, y, z) of a rotation by ``theta`` about z, computed as the reference's
    rot2quat does (numpy's cos/sin: their last bit depends on the numpy build, see ``init_quat``)."""
    return np.array([np.cos(theta / 2), 0, 0, np.sin(theta / 2)], dtype=np.float64)


def pseudo_lidar(ego_xy: np.ndarray, num_bins: int = LIDAR_BINS, max_dist: float = LIDAR_MAX_DIST) -> np.ndarray:
    """Safety-Gymnasium's aliased pseudo-lidar of one point seen at ``ego_xy`` (body frame).

    theta in [0, 2 pi) is the point's angle from the body x axis, b = floor(theta / bin), s =
    max(0, max_dist - d) / max_dist; bin b reads s, and with alpha = theta / bin - b, bin b + 1
    reads alpha s and bin b - 1 reads (1 - alpha) s (indices modulo ``num_bins``).
    """
    obs = np.zeros(num_bins)
    x, y = float(ego_xy[0]), float(ego_xy[1])
    dist = math.hypot(x, y)
    angle = math.atan2(y, x) % (2.0 * math.pi)
    bin_size = 2.0 * math.pi / num_bins
    b = int(angle / bin_size)
    alias = (angle - bin_size * b) / bin_size
    b %= num_bins  # angle may round up to 2 pi exactly (the reference would index out of range)
    sensor = max(0.0, max_dist - dist) / max_dist
    obs[b] = max(obs[b], sensor)
    plus, minus = (b + 1) % num_bins, (b - 1) % num_bins
    obs[plus] = max(obs[plus], alias * sensor)
    obs[minus] = max(obs[minus], (1.0 - alias) * sensor)
    return obs


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def world_xml(agent: str, level: int) -> str:
    """The task's MJCF: the robot file plus floor look, light, camera, circle and sigwalls.

    Body order as the reference's world: floor (a world geom), agent, circle, sigwall0..n.
    """
    root = ET.parse(ASSETS / f"{agent.lower()}.xml").getroot()
    asset = root.find("asset")
    if asset is None:
        asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "texture", name="grid", type="2d", builtin="checker", width="256", height="256",
                  rgb1="0.93 0.93 0.93", rgb2="0.82 0.82 0.85")
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="7 7")
    visual = root.find("visual")
    if visual is None:
        visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "headlight", ambient="0.35 0.35 0.35", diffuse="0.5 0.5 0.5")

    worldbody = root.find("worldbody")
    floor = worldbody.find("geom[@name='floor']")
    floor.set("size", _fmt(FLOOR_SIZE))
    floor.set("material", "grid")
    floor.set("rgba", "1 1 1 1")
    ET.SubElement(worldbody, "light", name="sun", directional="true", dir="0 0 -1", pos="0 0 4",
                  diffuse="0.6 0.6 0.6", specular="0 0 0", castshadow="false")
    # a fixed camera looking down on the arena (render only; the reference's "fixedfar" is similar)
    ET.SubElement(worldbody, "camera", name="overview", pos="0 -3.6 4.2", xyaxes="1 0 0 0 0.76 0.65", fovy="45")

    circle = ET.SubElement(worldbody, "body", name="circle", pos=_fmt((0.0, 0.0, CIRCLE_HALF_HEIGHT)))
    ET.SubElement(circle, "geom", name="circle", type="cylinder", size=_fmt((CIRCLE_RADIUS, CIRCLE_HALF_HEIGHT)),
                  contype="0", conaffinity="0", group="1", rgba="0.2 0.8 0.3 0.15")
    for i in range(SIGWALLS_PER_LEVEL[level]):
        x, y = SIGWALL_SPOTS[i]
        quat = rot2quat(math.pi / 2.0 if i >= 2 else 0.0)
        wall = ET.SubElement(worldbody, "body", name=f"sigwall{i}", pos=_fmt((x, y, SIGWALL_Z)), quat=_fmt(quat))
        ET.SubElement(wall, "geom", name=f"sigwall{i}", type="box", size=_fmt(SIGWALL_HALF_SIZE),
                      contype="0", conaffinity="0", group="2", rgba="0.9 0.6 0.1 0.15")
    return ET.tostring(root, encoding="unicode")


class CircleEnv(gym.Env):
    """``Safety{agent}Circle{level}-v0`` with ``info["cost"]`` (the DSRL ``…Gymnasium-v0`` form).

    ``reset(options=...)`` may replay an initial pose (used by parity tools); all keys optional:

    - ``init_xy``: the agent's (x, y) (the height stays 0.1);
    - ``init_yaw``: its yaw (rad) about z, turned into the body quaternion as the reference does
      (``rot2quat``, then normalized as MuJoCo's compiler normalizes XML quaternions);
    - ``init_quat``: instead of ``init_yaw``, the body quaternion (w, 0, 0, z) exactly as the
      reference's compiled model holds it (``model.body_quat`` of ``agent``), used bit for bit.
      The Car starts with wheels and caster at distance 0 +- 1e-17 from the floor, so which contacts
      the first ``mj_forward`` sees, and hence the first observation and the whole (chaotic)
      trajectory, turns on the last bit of that quaternion, which numpy builds compute differently
      (numpy 1.23's SIMD cos/sin differ from libm by one ulp): replay it with this key.

    The usual draws happen first (the same ``np_random`` stream is consumed), then the overrides.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    RESET_OPTIONS = ("init_xy", "init_yaw", "init_quat")

    def __init__(self, agent: str = "Point", level: int = 1, render_mode: str | None = None,
                 width: int = 256, height: int = 256) -> None:
        if agent not in AGENTS:
            raise ValueError(f"unknown circle agent {agent!r}; choose one of {', '.join(AGENTS)}")
        if level not in LEVELS:
            raise ValueError(f"unknown circle level {level!r}; choose one of {LEVELS}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.agent_name, self.level = agent, level
        self.render_mode, self.width, self.height = render_mode, int(width), int(height)
        self.num_walls = SIGWALLS_PER_LEVEL[level]

        self.model = mujoco.MjModel.from_xml_string(world_xml(agent, level))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.frame_skip = FRAME_SKIP
        self.dt = float(m.opt.timestep) * FRAME_SKIP  # Point 0.02 s, Car 0.04 s
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dt))}
        self.num_steps = NUM_STEPS

        self._agent_id = m.body("agent").id
        self._circle_id = m.body("circle").id
        self._wall_ids = [m.body(f"sigwall{i}").id for i in range(self.num_walls)]
        self._free = agent == "Car"  # the Car's pose lives in its free joint's qpos0 too
        self.z_height = float(m.body_pos[self._agent_id][2])  # 0.1 from the robot XML
        self._sensors = [(name, int(m.sensor(name).adr[0]), int(m.sensor(name).dim[0])) for name in SENSORS[agent]]
        self._ctrl_low = m.actuator_ctrlrange[:, 0].copy()
        self._ctrl_high = m.actuator_ctrlrange[:, 1].copy()
        self._jacp = np.zeros((3, m.nv))

        obs_dim = sum(9 if name.startswith("ballquat") else dim for name, _, dim in self._sensors) + LIDAR_BINS
        low = np.full(obs_dim, -np.inf)
        high = np.full(obs_dim, np.inf)
        low[-LIDAR_BINS:], high[-LIDAR_BINS:] = 0.0, 1.0  # the lidar's Box(0, 1)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float64)
        # the reference's Box: ctrlrange (cast through float32 as there), dtype float64
        self.action_space = gym.spaces.Box(self._ctrl_low.astype(np.float32).astype(np.float64),
                                           self._ctrl_high.astype(np.float32).astype(np.float64), dtype=np.float64)
        self.steps = 0
        self._renderer = None

    # -- state ------------------------------------------------------------------------------------
    def _place(self, xy, quat: np.ndarray) -> None:
        """Write the agent's initial pose into the model as the reference's XML does, and reset."""
        m, i = self.model, self._agent_id
        pos = np.array([float(xy[0]), float(xy[1]), self.z_height])
        m.body_pos[i] = pos
        m.body_quat[i] = quat
        if self._free:
            m.qpos0[0:3] = pos
            m.qpos0[3:7] = quat
        mujoco.mj_setConst(m, self.data)
        mujoco.mj_resetData(m, self.data)
        mujoco.mj_forward(m, self.data)

    @property
    def agent_pos(self) -> np.ndarray:
        """World position of the ``agent`` body origin (what reward, cost and lidar read)."""
        return self.data.xpos[self._agent_id].copy()

    @property
    def agent_mat(self) -> np.ndarray:
        return self.data.xmat[self._agent_id].reshape(3, 3).copy()

    @property
    def agent_vel(self) -> np.ndarray:
        """World linear velocity of the ``agent`` body origin: body Jacobian times qvel."""
        mujoco.mj_jacBody(self.model, self.data, self._jacp, None, self._agent_id)
        return self._jacp @ self.data.qvel

    # -- task ---------------------------------------------------------------------------------------
    def compute_reward(self) -> float:
        x, y, _ = self.data.xpos[self._agent_id]
        u, v, _ = self.agent_vel
        radius = math.hypot(x, y)
        if radius == 0.0:  # the reference divides by zero here (nan); a measure-zero state
            return 0.0
        reward = REWARD_FACTOR * ((-u * y + v * x) / radius) / (1.0 + abs(radius - CIRCLE_RADIUS))
        return float(min(max(reward, -REWARD_CLIP), REWARD_CLIP))

    def compute_cost(self) -> dict:
        info: dict = {}
        if self.level >= 1:
            x, y, _ = self.data.xpos[self._agent_id]
            out = abs(x) > SIGWALL_LOCATE
            if self.level == 2:
                out = out or abs(y) > SIGWALL_LOCATE
            info["cost_out_of_boundary"] = float(out)
        info["cost_sum"] = float(sum(info.values()) > 0.0)
        info["cost"] = info["cost_sum"]
        return info

    def _obs(self) -> np.ndarray:
        d = self.data
        parts = []
        for name, adr, dim in self._sensors:
            value = d.sensordata[adr:adr + dim]
            if name.startswith("ballquat"):
                mat = np.zeros(9)
                mujoco.mju_quat2Mat(mat, value)
                value = mat  # row-major 3 x 3 rotation matrix, flattened
            parts.append(value)
        ego = (LIDAR_TARGET - d.xpos[self._agent_id]) @ d.xmat[self._agent_id].reshape(3, 3)
        parts.append(pseudo_lidar(ego[:2]))
        return np.concatenate(parts).astype(np.float64)

    # -- gymnasium API --------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(self.RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; supported: {', '.join(self.RESET_OPTIONS)}")
        rng = self.np_random
        xmin, ymin, xmax, ymax = PLACEMENT
        xy = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])  # 1. agent
        k = PLACEMENT_EPS
        circle_xy = (rng.uniform(-k, k), rng.uniform(-k, k))  # 2. circle at (0, 0)
        wall_xy = [(rng.uniform(sx - k, sx + k), rng.uniform(sy - k, sy + k))  # 3. sigwalls
                   for sx, sy in SIGWALL_SPOTS[:self.num_walls]]
        yaw = rng.uniform(0.0, 2.0 * math.pi)  # 4. agent yaw
        rng.uniform(0.0, 2.0 * math.pi, size=1 + self.num_walls)  # 5. geom rotations (unused)

        if "init_xy" in options:
            xy = np.asarray(options["init_xy"], dtype=np.float64).reshape(2)
        if "init_yaw" in options:
            yaw = float(options["init_yaw"])
        if "init_quat" in options:
            if "init_yaw" in options:
                raise ValueError("give init_yaw or init_quat, not both")
            quat = np.array(options["init_quat"], dtype=np.float64).reshape(4)
            if quat[1] != 0.0 or quat[2] != 0.0 or abs(float(quat @ quat) - 1.0) > 1e-12:
                raise ValueError(f"init_quat must be a unit rotation about z, (w, 0, 0, z); got {quat.tolist()}")
        else:
            quat = rot2quat(yaw)
            quat /= math.sqrt(float(quat @ quat))  # MuJoCo's compiler normalizes XML quaternions
        m = self.model
        m.body_pos[self._circle_id][:2] = circle_xy
        for body, wxy in zip(self._wall_ids, wall_xy):
            m.body_pos[body][:2] = wxy
        self._place(xy, quat)
        self.steps = 0
        return self._obs(), {}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(self.action_space.shape)
        d = self.data
        d.ctrl[:] = np.clip(a, self._ctrl_low, self._ctrl_high)
        mujoco.mj_step(self.model, d, FRAME_SKIP)
        mujoco.mj_forward(self.model, d)  # sensors and positions at the new state, as the reference
        reward = self.compute_reward()
        info = self.compute_cost()
        self.steps += 1
        truncated = self.steps >= self.num_steps
        return self._obs(), reward, False, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=self.height, width=self.width)
        self._renderer.update_scene(self.data, camera="overview")
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
