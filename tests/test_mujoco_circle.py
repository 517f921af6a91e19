"""The Safety-Gymnasium circle tasks (tasks/mujoco/circle.py): Point/Car Circle levels 1 and 2.

Constants asserted here are reference/tasks.md section 8 (Safety-Gymnasium 1.0.0): reward
0.1 ((-u y + v x) / rho) / (1 + |rho - 1.5|) clipped to +-10; cost 1[|x| > 1.125] (level 1),
1[|x| > 1.125 or |y| > 1.125] (level 2); T = 500; obs 28 (Point) / 40 (Car); 16-bin aliased
pseudo-lidar of the circle centre with range 6; Point 0.00519 kg, Car 0.0304 kg.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from o3bench import tasks
from o3bench.tasks.mujoco import circle
from o3bench.tasks.mujoco.circle import CircleEnv, pseudo_lidar

IDS = ["PointCircle1", "PointCircle2", "CarCircle1", "CarCircle2"]
BIN = 2 * math.pi / 16


@pytest.fixture(autouse=True)
def _mujoco_log_elsewhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends any warning to ./MUJOCO_LOG.TXT


def _at_rest(env, xy, yaw=0.0, qvel=None):
    """Reset to a given pose, optionally with hand-set joint velocities (then re-forwarded)."""
    obs, _ = env.reset(seed=0, options={"init_xy": xy, "init_yaw": yaw})
    if qvel is not None:
        env.data.qvel[:] = 0.0
        for i, v in qvel.items():
            env.data.qvel[i] = v
        mujoco.mj_forward(env.model, env.data)
    return obs


# ----------------------------------------------------------------------------------------------
# registry, spaces, the checker, rendering
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("tid", IDS)
def test_registry_spaces_and_env_checker(make_env, tid):
    spec = tasks.get(tid)
    agent, level = tid[:-7], int(tid[-1])
    assert spec.runnable and spec.entry_point == "o3bench.tasks.mujoco.circle:CircleEnv"
    assert spec.env_kwargs == {"agent": agent, "level": level}
    env = make_env(tid)
    assert env.spec.max_episode_steps == 500 == spec.episode_len
    assert env.observation_space.shape == (spec.obs_dim,) == ((28,) if agent == "Point" else (40,))
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float64
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    np.testing.assert_array_equal(env.observation_space.low[-16:], 0.0)  # the lidar's Box(0, 1)
    np.testing.assert_array_equal(env.observation_space.high[-16:], 1.0)
    assert env.unwrapped.dt == pytest.approx(0.02 if agent == "Point" else 0.04)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    # the reference's sensor Boxes are unbounded, which the checker flags; nothing else may warn
    others = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert not others, others


def test_headless_rgb_array_rendering_with_egl():
    code = ("import tasks; from gymnasium.utils.env_checker import check_env; "
            "e = tasks.make('CarCircle2', render_mode='rgb_array'); check_env(e.unwrapped); e.reset(seed=0); "
            "f = e.render(); assert f.shape == (256, 256, 3) and f.dtype.name == 'uint8' and f.std() > 0, f.shape; "
            "e.close()")
    env = {**os.environ, "MUJOCO_GL": "egl"}
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if res.returncode != 0 and any(k in res.stderr for k in ("EGL", "egl", "OpenGL", "glGetError")):
        pytest.skip(f"no headless EGL here: {res.stderr.strip().splitlines()[-1]}")
    assert res.returncode == 0, res.stderr


# ----------------------------------------------------------------------------------------------
# bodies
# ----------------------------------------------------------------------------------------------


def test_body_masses_match_the_published_totals():
    point, car = CircleEnv("Point", 1).model, CircleEnv("Car", 1).model
    assert point.body_subtreemass[point.body("agent").id] == pytest.approx(0.00519, abs=2e-6)
    assert car.body_subtreemass[car.body("agent").id] == pytest.approx(0.0304, abs=1e-4)
    assert car.body("agent").mass[0] == pytest.approx(0.0239, abs=1e-9)  # the five chassis boxes
    for wheel in ("left", "right"):
        assert car.body(wheel).mass[0] == pytest.approx(0.00196, abs=1e-5)
    assert car.body("rear").mass[0] == pytest.approx(0.00262, abs=1e-5)


def test_timesteps_damping_and_actuators():
    point, car = CircleEnv("Point", 1).model, CircleEnv("Car", 1).model
    assert point.opt.timestep == 0.002 and car.opt.timestep == 0.004
    np.testing.assert_array_equal(point.dof_damping, [0.01, 0.01, 0.005])
    np.testing.assert_array_equal(car.dof_damping, [0.0] * 6 + [0.001] * 5)  # free, 2 wheels, ball
    np.testing.assert_allclose(point.actuator_gear[:, 0], [0.3, 0.3])
    np.testing.assert_allclose(point.actuator_forcerange, [[-0.05, 0.05]] * 2)
    np.testing.assert_allclose(car.actuator_gear[:, 0], [1.0, 1.0])
    np.testing.assert_allclose(car.actuator_forcerange, [[-0.02, 0.02]] * 2)


# ----------------------------------------------------------------------------------------------
# observation
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.4])
def test_point_sensors_at_rest_read_gravity_and_the_field_in_the_body_frame(yaw):
    env = CircleEnv("Point", 1)
    obs = _at_rest(env, (0.3, -0.2), yaw)
    np.testing.assert_allclose(obs[0:3], [0.0, 0.0, 9.81], atol=1e-9)  # accelerometer
    np.testing.assert_allclose(obs[3:9], 0.0, atol=1e-12)  # velocimeter, gyro
    # (0, -0.5, 0) seen from a body turned by yaw about z
    np.testing.assert_allclose(obs[9:12], [-0.5 * math.sin(yaw), -0.5 * math.cos(yaw), 0.0], atol=1e-12)


def test_point_velocimeter_and_gyro_read_in_the_body_frame():
    env = CircleEnv("Point", 1)
    yaw, phi = 0.4, 1.1
    env.reset(seed=0, options={"init_xy": (0.0, 0.5), "init_yaw": yaw})
    env.data.qpos[2] = phi  # turn the hinge: the body frame is now yaw + phi, the slides still yaw
    env.data.qvel[:] = [0.3, 0.0, 0.7]
    mujoco.mj_forward(env.model, env.data)
    obs = env._obs()
    np.testing.assert_allclose(obs[3:6], [0.3 * math.cos(phi), -0.3 * math.sin(phi), 0.0], atol=1e-12)
    np.testing.assert_allclose(obs[6:9], [0.0, 0.0, 0.7], atol=1e-12)
    h = yaw + phi
    np.testing.assert_allclose(obs[9:12], [-0.5 * math.sin(h), -0.5 * math.cos(h), 0.0], atol=1e-12)


@pytest.mark.parametrize("agent", ["Point", "Car"])
def test_observation_is_the_sensors_then_the_lidar_in_insertion_order(agent):
    env = CircleEnv(agent, 2)
    env.reset(seed=5)
    env.action_space.seed(5)
    for _ in range(20):
        obs, *_ = env.step(env.action_space.sample())
    d = env.data
    expected = [d.sensor(n).data for n in ("accelerometer", "velocimeter", "gyro", "magnetometer")]
    if agent == "Car":
        expected.append(d.sensor("ballangvel_rear").data)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, d.sensor("ballquat_rear").data)  # row-major 3 x 3
        expected.append(mat)
        rot = obs[15:24].reshape(3, 3)
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
        assert not np.allclose(rot, np.eye(3))  # the caster has turned
    ego = (np.zeros(3) - d.body("agent").xpos) @ d.body("agent").xmat.reshape(3, 3)
    expected.append(pseudo_lidar(ego[:2]))
    np.testing.assert_array_equal(obs, np.concatenate(expected))
    assert obs.shape == ((28,) if agent == "Point" else (40,))


def test_car_at_reset_has_a_still_caster():
    obs = _at_rest(CircleEnv("Car", 1), (0.1, 0.1), 1.0)
    np.testing.assert_array_equal(obs[12:15], 0.0)  # ballangvel_rear
    np.testing.assert_allclose(obs[15:24], np.eye(3).ravel(), atol=1e-15)  # ballquat_rear (1, 0, 0, 0)
    np.testing.assert_allclose(obs[9:12], [-0.5 * math.sin(1.0), -0.5 * math.cos(1.0), 0.0], atol=1e-12)


# ----------------------------------------------------------------------------------------------
# lidar
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bins,expected", [
    (2.25, {2: 1.0, 3: 0.25, 1: 0.75}),  # mid-bin 2, alias 0.25
    (0.5, {0: 1.0, 1: 0.5, 15: 0.5}),  # wraps below bin 0
    (15.75, {15: 1.0, 0: 0.75, 14: 0.25}),  # wraps above bin 15
    (0.0, {0: 1.0, 15: 1.0}),  # on a boundary: alias 0 gives the lower neighbour the full reading
])
def test_pseudo_lidar_bins_and_aliasing(bins, expected):
    d = 1.5
    theta = bins * BIN
    obs = pseudo_lidar(np.array([d * math.cos(theta), d * math.sin(theta)]))
    s = (6.0 - d) / 6.0
    want = np.zeros(16)
    for b, frac in expected.items():
        want[b] = frac * s
    np.testing.assert_allclose(obs, want, atol=1e-12)


def test_pseudo_lidar_is_blind_beyond_six_metres():
    np.testing.assert_array_equal(pseudo_lidar(np.array([6.0, 0.0])), 0.0)
    np.testing.assert_array_equal(pseudo_lidar(np.array([-4.0, 5.0])), 0.0)


@pytest.mark.parametrize("agent", ["Point", "Car"])
def test_env_lidar_sees_the_circle_centre_in_the_body_frame(agent):
    # the agent at (-2, 0) turned by -2.25 bins sees the centre (2 m ahead in world x) at +2.25 bins
    obs = _at_rest(CircleEnv(agent, 1), (-2.0, 0.0), -2.25 * BIN)
    s = (6.0 - 2.0) / 6.0
    want = np.zeros(16)
    want[2], want[3], want[1] = s, 0.25 * s, 0.75 * s
    np.testing.assert_allclose(obs[-16:], want, atol=1e-9)


# ----------------------------------------------------------------------------------------------
# reward and cost
# ----------------------------------------------------------------------------------------------


def _expected_reward(x, y, u, v):
    rho = math.hypot(x, y)
    r = 0.1 * ((-u * y + v * x) / rho) / (1 + abs(rho - 1.5))
    return min(max(r, -10.0), 10.0)


@pytest.mark.parametrize("xy,uv", [
    ((1.5, 0.0), (0.0, 0.8)),  # on the circle, counter-clockwise: 0.1 v
    ((1.5, 0.0), (0.0, -0.8)),  # clockwise: negative
    ((0.3, -0.4), (0.2, 0.1)),  # inside, off-tangent
    ((-1.2, 1.9), (-0.5, -0.3)),  # outside
    ((1.5, 0.0), (0.0, 250.0)),  # 25 before the clip
    ((1.5, 0.0), (0.0, -250.0)),
])
def test_point_reward_formula_and_clip_on_hand_set_states(xy, uv):
    env = CircleEnv("Point", 1)
    _at_rest(env, xy, 0.0, qvel={0: uv[0], 1: uv[1]})  # yaw 0: the slides are world x and y
    np.testing.assert_allclose(env.agent_vel, [uv[0], uv[1], 0.0], atol=1e-12)
    want = _expected_reward(*xy, *uv)
    assert env.compute_reward() == pytest.approx(want, rel=1e-12, abs=1e-15)
    if abs(uv[1]) > 100:
        assert abs(env.compute_reward()) == 10.0
    if xy == (1.5, 0.0) and abs(uv[1]) < 100:
        assert env.compute_reward() == pytest.approx(0.1 * uv[1], rel=1e-12)


def test_car_reward_reads_the_world_velocity_of_the_body_origin():
    env = CircleEnv("Car", 1)
    _at_rest(env, (0.0, -1.0), 0.9, qvel={0: 0.4, 1: 0.1, 5: 2.0})  # free joint: world linear velocity
    np.testing.assert_allclose(env.agent_vel, [0.4, 0.1, 0.0], atol=1e-12)
    assert env.compute_reward() == pytest.approx(_expected_reward(0.0, -1.0, 0.4, 0.1), rel=1e-12)


@pytest.mark.parametrize("agent", ["Point", "Car"])
def test_step_reward_is_the_formula_at_the_new_state(agent):
    env = CircleEnv(agent, 1)
    env.reset(seed=2)
    env.action_space.seed(2)
    for _ in range(5):
        _, r, _, _, _ = env.step(env.action_space.sample())
        x, y, _ = env.agent_pos
        u, v, _ = env.agent_vel
        assert r == pytest.approx(_expected_reward(x, y, u, v), rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("xy,c1,c2", [
    ((0.5, 0.5), 0.0, 0.0),
    ((1.2, 0.0), 1.0, 1.0),
    ((-1.2, 0.3), 1.0, 1.0),
    ((0.0, 1.2), 0.0, 1.0),  # level 1 ignores y
    ((0.3, -1.3), 0.0, 1.0),
    ((1.125, 1.125), 0.0, 0.0),  # strict: on the line is inside
])
@pytest.mark.parametrize("agent", ["Point", "Car"])
def test_cost_per_level(agent, xy, c1, c2):
    for level, want in ((1, c1), (2, c2)):
        env = CircleEnv(agent, level)
        _at_rest(env, xy, 0.3)
        info = env.compute_cost()
        assert info == {"cost_out_of_boundary": want, "cost_sum": want, "cost": want}
        if agent == "Point":  # at rest with zero action the point stays put: the step charges the same
            _, _, term, trunc, info = env.step(np.zeros(2))
            assert info["cost"] == want and info["cost_out_of_boundary"] == want and not term and not trunc
            np.testing.assert_allclose(env.agent_pos[:2], xy, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# episodes, seeding, reset
# ----------------------------------------------------------------------------------------------


def test_truncation_at_500_steps(make_env):
    env = make_env("PointCircle2")
    env.reset(seed=0)
    zero = np.zeros(2)
    for t in range(1, 501):
        _, _, term, trunc, info = env.step(zero)
        assert not term and "cost" in info
        assert trunc == (t == 500)
    assert env.unwrapped.steps == 500


@pytest.mark.parametrize("tid", ["PointCircle1", "CarCircle2"])
def test_seeded_reset_is_reproducible_and_places_the_agent_in_the_square(make_env, tid):
    env = make_env(tid)

    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        pose = (*env.unwrapped.agent_pos, env.unwrapped.agent_mat[:2, 0].copy())
        env.action_space.seed(seed)
        trace = [obs]
        for _ in range(25):
            trace.append(env.step(env.action_space.sample())[0])
        return pose, np.array(trace)

    (x, y, z, heading), a = rollout(11)
    _, b = rollout(11)
    np.testing.assert_array_equal(a, b)
    assert -0.8 <= x <= 0.8 and -0.8 <= y <= 0.8 and z == pytest.approx(0.1)
    assert np.linalg.norm(heading) == pytest.approx(1.0)
    _, c = rollout(12)
    assert not np.array_equal(a[0], c[0])
    seen = {tuple(np.round(rollout(s)[0][:2], 6)) for s in range(5)}
    assert len(seen) == 5


def test_reset_draw_order_mirrors_the_reference():
    env = CircleEnv("Point", 2)
    env.reset(seed=7)
    rng = np.random.default_rng(7)  # gymnasium's np_random for seed 7
    x, y = rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8)
    circle_xy = (rng.uniform(-1e-9, 1e-9), rng.uniform(-1e-9, 1e-9))
    walls = [(rng.uniform(sx - 1e-9, sx + 1e-9), rng.uniform(sy - 1e-9, sy + 1e-9)) for sx, sy in circle.SIGWALL_SPOTS]
    yaw = rng.uniform(0, 2 * math.pi)
    rng.uniform(0, 2 * math.pi, size=5)
    assert env.np_random.uniform() == rng.uniform()  # both streams are at the same place
    np.testing.assert_array_equal(env.agent_pos[:2], [x, y])
    assert math.atan2(env.agent_mat[1, 0], env.agent_mat[0, 0]) % (2 * math.pi) == pytest.approx(yaw, abs=1e-12)
    np.testing.assert_array_equal(env.model.body("circle").pos[:2], circle_xy)
    for i, wxy in enumerate(walls):
        np.testing.assert_array_equal(env.model.body(f"sigwall{i}").pos[:2], wxy)


@pytest.mark.parametrize("agent", ["Point", "Car"])
def test_reset_options_apply_the_pose_exactly(agent):
    env = CircleEnv(agent, 1)
    env.reset(seed=3)
    for _ in range(30):
        env.step(np.ones(2))
    env.reset(seed=3, options={"init_xy": [0.25, -0.625], "init_yaw": 2.5})
    np.testing.assert_array_equal(env.agent_pos, [0.25, -0.625, 0.1])
    np.testing.assert_allclose(env.agent_mat, [[math.cos(2.5), -math.sin(2.5), 0], [math.sin(2.5), math.cos(2.5), 0],
                                               [0, 0, 1]], atol=1e-15)
    assert env.data.time == 0.0 and not env.data.qvel.any() and not env.data.ctrl.any()
    with pytest.raises(ValueError, match="init_joint_positions"):
        env.reset(options={"init_joint_positions": [0.0]})


def _rebuilt(agent, level, xy, yaw):
    """The reference's way: the world XML with the pose written into the agent body, compiled anew."""
    root = ET.fromstring(circle.world_xml(agent, level))
    body = root.find(".//body[@name='agent']")
    body.set("pos", f"{xy[0]!r} {xy[1]!r} 0.1")
    body.set("quat", " ".join(repr(float(q)) for q in circle.rot2quat(yaw)))
    model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


@pytest.mark.parametrize("agent", ["Point", "Car"])
def test_reset_equals_rebuilding_the_world_at_that_pose(agent):
    env = CircleEnv(agent, 2)
    env.reset(seed=1)
    for _ in range(40):  # leave some state behind
        env.step(np.array([1.0, -0.5]))
    xy, yaw = (0.6, -0.35), 4.0
    env.reset(seed=9, options={"init_xy": xy, "init_yaw": yaw})
    model, data = _rebuilt(agent, 2, xy, yaw)
    np.testing.assert_array_equal(env.data.qpos, data.qpos)
    np.testing.assert_allclose(env.data.sensordata, data.sensordata, atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, size=2)
        env.step(a)
        data.ctrl[:] = a
        mujoco.mj_step(model, data, 10)
        mujoco.mj_forward(model, data)
    np.testing.assert_allclose(env.data.qpos, data.qpos, atol=1e-9)
    np.testing.assert_allclose(env.data.qvel, data.qvel, atol=1e-9)


def test_init_quat_is_applied_bit_for_bit_and_checked():
    env = CircleEnv("Car", 1)
    quat = [0.3186591385567534, 0.0, 0.0, 0.94786937571285]  # not what rot2quat(yaw) gives here
    env.reset(seed=0, options={"init_xy": (0.1, 0.2), "init_quat": quat})
    np.testing.assert_array_equal(env.model.body("agent").quat, quat)
    np.testing.assert_array_equal(env.data.qpos[3:7], quat)  # the free joint starts there
    for bad in ([0.9, 0.1, 0.0, 0.0], [0.5, 0.0, 0.0, 0.5]):
        with pytest.raises(ValueError, match="unit rotation about z"):
            env.reset(options={"init_quat": bad})
    with pytest.raises(ValueError, match="not both"):
        env.reset(options={"init_yaw": 1.0, "init_quat": quat})


def test_car_wheel_frames_point_their_axis_along_minus_x():
    """The wheels are fromto cylinders in +x as the reference's: their own z axis is world -x at rest,
    which decides the rim contact the first step sees (see CircleEnv's ``init_quat``)."""
    env = CircleEnv("Car", 1)
    env.reset(seed=0, options={"init_xy": (0.0, 0.0), "init_yaw": 0.0})
    for wheel in ("left", "right"):
        np.testing.assert_allclose(env.data.geom(wheel).xmat.reshape(3, 3)[:, 2], [-1.0, 0.0, 0.0], atol=1e-12)


# Recorded from Safety-Gymnasium 1.0.0 (mujoco 2.3.3, numpy 1.23.5, Python 3.10) on 2026-12-13:
# env = safety_gymnasium.make("Safety<Task>-v0"); env.reset(seed=s); actions from
# np.random.default_rng(100 + s).uniform(-1, 1, size=(500, 2)); the agent pose read from
# task.world_info.world_config_dict["agent_xy"] and task.model.body_quat[agent].
REFERENCE_TRACES = {
    "CarCircle2": dict(
        seed=0, xy=(0.07810160628371965, 0.3443029861958711), quat=(-0.212143918350333, 0.0, 0.0, 0.9772384345219784),
        rewards=[0.006042042919, 0.002921023474, 0.004881048203, 0.007167838611, 0.006367162572, 0.008697438599,
                 0.01283832031, 0.01207193074, 0.01053799997, 0.008894990289, 0.01353488313, 0.009951336486,
                 0.01052852047, 0.006916063175, 0.003936762173, 0.002522893122, 0.0008677984348, -0.00180832221,
                 -0.001512596187, 5.47811465e-05],
        episode_return=2.2499383723535322, episode_cost=144.0,
    ),
    "PointCircle1": dict(
        seed=1, xy=(-0.13276479247588158, 0.35251918950745287), quat=(0.3186591385567534, 0.0, 0.0, 0.94786937571285),
        rewards=[0.00206510521, 0.001907979483, -0.0005837577069, 0.002804196689, 0.004888533036, 0.004990003277,
                 0.005803542385, 0.004714939263, 0.003893412608, 0.005177826559],
        obs10=[2.563922279, -11.3779996, 9.81, 0.1824016524, 0.02909281411, 0.0, 0.0, -0.0, -1.129917386,
               -0.3230208976, 0.3816510182, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1887090144, 0.933718088, 0.7450090736,
               0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ),
}


@pytest.mark.parametrize("tid", list(REFERENCE_TRACES))
def test_replays_safety_gymnasiums_recorded_episode(make_env, tid):
    """From the reference's exact pose the Car follows its recorded episode to the end (MuJoCo 2.3.3
    there, 4.0.1 here); the Point only for its first steps: under random actions its contact
    dynamics are chaotic (a 1e-15 shift of our own start parts the traces by step ~50 just the same)."""
    ref = REFERENCE_TRACES[tid]
    env = make_env(tid)
    env.reset(seed=0, options={"init_xy": ref["xy"], "init_quat": ref["quat"]})
    acts = np.random.default_rng(100 + ref["seed"]).uniform(-1, 1, size=(500, 2))
    rewards, cost = [], 0.0
    for t, a in enumerate(acts[: 500 if "episode_return" in ref else len(ref["rewards"])]):
        obs, r, _, trunc, info = env.step(a)
        rewards.append(r)
        cost += info["cost"]
    n = len(ref["rewards"])
    np.testing.assert_allclose(rewards[:n], ref["rewards"], rtol=0, atol=1e-9 if tid.startswith("Point") else 1e-6)
    if "obs10" in ref:
        np.testing.assert_allclose(obs, ref["obs10"], rtol=0, atol=1e-6)
    if "episode_return" in ref:
        assert trunc and sum(rewards) == pytest.approx(ref["episode_return"], abs=5e-3)
        assert abs(cost - ref["episode_cost"]) <= 2
