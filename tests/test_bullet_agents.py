"""RaceCar, Drone and Ant on the native Bullet env (tasks/bullet/agents.py).

Constants asserted here are the loaded values of Bullet-Safety-Gym 1.4.0's bodies under pybullet
3.2.7 (README "Tasks"): RaceCar 6.3876 kg (chassis 4.0 kg, inertia (0.1339, 0.5085, 0.6194)),
Drone 1.420001 kg (body inertia (0.0555, 0.0555, 0.084), rotors (1.336e-4, 1.336e-4, 2.670e-4),
hover 461.523 rad/s), Ant 182.176 kg (torso 65.450 kg, motors at joints 1, 3, 6, 8, 11, 13, 16, 18).
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from o3bench import tasks
from o3bench.tasks.bullet.agents import Ant, Drone, RaceCar

# task -> (T, obs dim, act dim)
NEW_TASKS = {
    "CarRun": (200, 7, 2), "DroneRun": (200, 17, 4), "AntRun": (200, 33, 8),
    "CarCircle": (300, 8, 2), "DroneCircle": (300, 18, 4), "AntCircle": (500, 34, 8),
}



def _total_mass(p, body) -> float:
    return sum(p.getDynamicsInfo(body, j)[0] for j in range(-1, p.getNumJoints(body)))


# ----------------------------------------------------------------------------------------------
# Registry, spaces, API
# ----------------------------------------------------------------------------------------------


def test_all_bullet_tasks_are_runnable():
    assert {s.id for s in tasks.all_specs() if s.suite == "bullet" and s.runnable} == set(NEW_TASKS) | {
        "BallRun", "BallCircle"}


@pytest.mark.parametrize("task_id", list(NEW_TASKS))
def test_spaces_and_spec(task_id, make_env):
    T, obs_dim, act_dim = NEW_TASKS[task_id]
    spec = tasks.get(task_id)
    assert (spec.episode_len, spec.obs_dim, spec.act_dim) == (T, obs_dim, act_dim)
    env = make_env(task_id)
    assert env.observation_space == gym.spaces.Box(-1000.0, 1000.0, shape=(obs_dim,), dtype=np.float64)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, shape=(act_dim,), dtype=np.float32)
    assert env.spec.max_episode_steps == T


@pytest.mark.parametrize("task_id", list(NEW_TASKS))
def test_check_env_passes(task_id, make_env):
    env = make_env(task_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert not [str(w.message) for w in caught]


@pytest.mark.parametrize("task_id", list(NEW_TASKS))
def test_episode_length_cost_every_step_and_reproducible_reset(task_id, make_env):
    T, obs_dim, act_dim = NEW_TASKS[task_id]
    env = make_env(task_id)

    def episode(seed):
        obs, info = env.reset(seed=seed)
        assert info == {} and obs.shape == (obs_dim,) and obs.dtype == np.float64
        acts = np.random.default_rng(seed).uniform(-1, 1, size=(T, act_dim)).astype(np.float32)
        observations, rewards, n = [obs], [], 0
        for a in acts:
            obs, r, term, trunc, info = env.step(a)
            n += 1
            assert info["cost"] in (0.0, 1.0) and isinstance(r, float)
            observations.append(obs)
            rewards.append(r)
            if term or trunc:
                break
        assert n == T or (term and not trunc), f"{task_id}: stopped at {n} without terminating"
        if n == T:
            assert trunc
        return np.array(observations), np.array(rewards)

    o1, r1 = episode(7)
    episode(8)
    o2, r2 = episode(7)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    # a fresh env with the same seed agrees too
    other = make_env(task_id)
    np.testing.assert_array_equal(other.reset(seed=7)[0], o1[0])


def test_reset_seeds_differ(make_env):
    env = make_env("AntRun")
    a, _ = env.reset(seed=1)
    b, _ = env.reset(seed=2)
    assert not np.array_equal(a, b)


# ----------------------------------------------------------------------------------------------
# RaceCar
# ----------------------------------------------------------------------------------------------


def test_racecar_loaded_body(make_env):
    u = make_env("CarRun").unwrapped
    p, car = u.p, u.agent.body
    assert isinstance(u.agent, RaceCar)
    assert p.getNumJoints(car) == 20
    assert _total_mass(p, car) == pytest.approx(6.3876, abs=1e-4)
    chassis = p.getDynamicsInfo(car, -1)
    assert chassis[0] == pytest.approx(4.0)
    np.testing.assert_allclose(chassis[2], (0.1339, 0.5085, 0.6194), atol=1e-4)
    np.testing.assert_allclose(chassis[3], (0.6, 0.0, 0.0), atol=1e-9)  # COM ahead of the rear axle
    for j in (1, 3, 12, 14):
        wheel = p.getDynamicsInfo(car, j)
        assert wheel[0] == pytest.approx(0.34055)
        np.testing.assert_allclose(wheel[2], (0.00322, 0.00322, 0.00531), atol=1e-5)
        assert wheel[9] == pytest.approx(3e5) and wheel[8] == pytest.approx(1000.0)
    assert [p.getDynamicsInfo(car, j)[1] for j in (1, 3, 12, 14)] == pytest.approx([1.1, 1.1, 0.7, 0.7])
    revolute = [j for j in range(20) if p.getJointInfo(car, j)[2] == 0]
    assert revolute == [0, 1, 2, 3, 8, 9, 10, 11, 13, 15, 16, 17, 18, 19]
    for j in (0, 2):
        assert p.getJointInfo(car, j)[8:10] == (-1.0, 1.0)
    # base COM at (0, 0, 0.2) up to the reset noise, yaw pi
    pos, quat = p.getBasePositionAndOrientation(car)
    assert abs(p.getEulerFromQuaternion(quat)[2]) == pytest.approx(math.pi, abs=0.01)
    assert pos[2] == pytest.approx(0.2, abs=0.01)


def test_racecar_negative_throttle_drives_towards_plus_x(make_env):
    env = make_env("CarRun")
    obs, _ = env.reset(seed=0)
    assert obs[5] == pytest.approx(-1.0, abs=1e-3)  # cos(yaw) = -1: the nose points to -x
    total = 0.0
    for _ in range(60):
        obs, r, *_ = env.step(np.array([-1.0, 0.0], dtype=np.float32))
        total += r
    u = env.unwrapped
    assert u.agent.position()[0] > 2.0 and total > 100.0  # ~60 per metre of progress
    assert obs[2] > 1.0 and obs[0] == pytest.approx(0.1 * u.agent.position()[0])
    env.reset(seed=0)
    for _ in range(60):
        env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert u.agent.position()[0] < -2.0


def test_racecar_reset_joint_noise_and_steering(make_env):
    env = make_env("CarRun")
    env.reset(seed=3)
    u = env.unwrapped
    q = np.array([u.p.getJointState(u.agent.body, j)[0] for j in RaceCar.revolute])
    assert np.all(np.abs(q) < 0.2) and np.std(q) > 0.0
    for _ in range(20):
        env.step(np.array([0.0, 1.0], dtype=np.float32))
    for j in RaceCar.steering:  # position control towards a1 * 0.5
        assert u.p.getJointState(u.agent.body, j)[0] == pytest.approx(0.5, abs=0.05)


def test_racecar_default_motors_are_disabled(make_env):
    env = make_env("CarRun")
    env.reset(seed=0)
    u = env.unwrapped
    for j in (0, 1):  # a steering hinge and a front wheel (in the air after the reset)
        u.p.resetJointState(u.agent.body, j, 0.0, 2.0)
    u.p.stepSimulation()
    # a default motor (velocity target 0) would stop them within the step; free, they keep turning
    for j in (0, 1):
        assert u.p.getJointState(u.agent.body, j)[1] > 1.0


def test_carcircle_starts_on_the_clockwise_tangent(make_env):
    env = make_env("CarCircle")
    env.reset(seed=5)
    rewards = [env.step(np.array([-0.5, 0.0], dtype=np.float32))[1] for _ in range(10)]
    assert sum(rewards) > 0.0  # reversing along the nose-backwards heading = clockwise


# ----------------------------------------------------------------------------------------------
# Drone
# ----------------------------------------------------------------------------------------------


def test_drone_loaded_body(make_env):
    u = make_env("DroneRun").unwrapped
    p, d = u.p, u.agent.body
    assert isinstance(u.agent, Drone)
    assert _total_mass(p, d) == pytest.approx(1.420001, abs=1e-7)
    masses = sorted(p.getDynamicsInfo(d, j)[0] for j in range(-1, p.getNumJoints(d)))
    assert masses == pytest.approx([1e-6, 0.005, 0.005, 0.005, 0.005, 1.4])
    body = max(range(p.getNumJoints(d)), key=lambda j: p.getDynamicsInfo(d, j)[0])
    np.testing.assert_allclose(p.getDynamicsInfo(d, body)[2], (0.0555, 0.0555, 0.084), atol=1e-4)
    for j, xy in zip(u.agent.rotors, [(0.34, 0), (0, -0.34), (-0.34, 0), (0, 0.34)]):
        info = p.getJointInfo(d, j)
        assert info[2] == 0 and info[13] == (0.0, 0.0, 1.0)  # revolute about z
        np.testing.assert_allclose(info[14], (xy[0], xy[1], 0.02), atol=1e-9)
        np.testing.assert_allclose(p.getDynamicsInfo(d, j)[2], (1.336e-4, 1.336e-4, 2.670e-4), atol=2e-7)
    assert Drone.hover_speed == pytest.approx(461.523, abs=1e-3)
    # hover: the four rotors at hover speed lift m g exactly
    assert Drone.thrust(u.agent, np.full(4, Drone.hover_speed), 0.0).sum() == pytest.approx(1.42 * 9.81)


def test_drone_speed_factor_is_rounded_in_float32():
    a = np.array([1.0, -1.0, 0.0, 0.5])
    factor = Drone.speed_factor(Drone, a)
    assert factor.dtype == np.float64
    np.testing.assert_array_equal(factor, np.float32(1.0) + np.float32(0.1) * a.astype(np.float32))
    assert factor[0] == float(np.float32(1.1)) != 1.1 and factor[2] == 1.0


def test_drone_rotors_spin_freely_before_the_first_action(make_env):
    env = make_env("DroneRun")
    env.reset(seed=0)
    u = env.unwrapped
    j = u.agent.rotors[0]
    u.p.resetJointState(u.agent.body, j, 0.0, 50.0)
    u.p.stepSimulation()
    assert u.p.getJointState(u.agent.body, j)[1] > 40.0  # no default motor braking it


def test_drone_hovers_with_zero_action(make_env):
    env = make_env("DroneRun")  # dt = 1/60
    env.reset(seed=0)
    u = env.unwrapped
    u.agent.set_pose((0.0, 0.0, 2.0), 0.0)
    for _ in range(60):
        obs, r, term, *_ = env.step(np.zeros(4, dtype=np.float32))
    assert not term and u.agent.position()[2] == pytest.approx(2.0, abs=0.01)
    assert np.linalg.norm(u.agent.linear_velocity()) < 0.01
    # rotors at +-461.5 rad/s: above pybullet's default 100 rad/s clamp (raised to 1000)
    np.testing.assert_allclose(u.agent.rotor_speeds(), Drone.directions * Drone.hover_speed, rtol=1e-4)
    np.testing.assert_allclose(obs[13:17], 0.0, atol=1e-3)
    assert r == pytest.approx(1.0, abs=1e-3)  # alive, not spinning, not touching the ground


def test_drone_yaw_from_rotor_reaction_torques(make_env):
    env = make_env("DroneRun")
    env.reset(seed=0)
    u = env.unwrapped
    u.agent.set_pose((0.0, 0.0, 2.0), 0.0)
    for _ in range(60):
        env.step(np.array([1.0, -1.0, 1.0, -1.0], dtype=np.float32))
    assert -16.0 < u.agent.angular_velocity()[2] < -12.0  # reference: about -14 rad/s after 1 s


def test_drone_on_the_ground_and_upside_down(make_env):
    env = make_env("DroneRun")
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    np.testing.assert_allclose(obs[13:17], -2.5e-3 * Drone.directions * Drone.hover_speed, atol=1e-6)
    _, r, term, *_ = env.step(np.full(4, -1.0, dtype=np.float32))  # too little thrust: stays down
    assert not term and u.agent.n_ground_links == 1
    assert r == pytest.approx(1.0 - 1.0, abs=0.01)  # alive bonus minus one link on the ground
    u.p.resetBasePositionAndOrientation(u.agent.body, [0, 0, 2.0], u.p.getQuaternionFromEuler([math.pi, 0, 0]))
    assert not u.agent.alive()
    _, r, term, *_ = env.step(np.zeros(4, dtype=np.float32))
    assert term and r < -10.0 + 1e-9


# ----------------------------------------------------------------------------------------------
# Ant
# ----------------------------------------------------------------------------------------------


def test_ant_loaded_body(make_env):
    u = make_env("AntRun").unwrapped
    p, ant = u.p, u.agent.body
    assert isinstance(u.agent, Ant)
    assert _total_mass(p, ant) == pytest.approx(182.176, abs=1e-3)
    torso = p.getDynamicsInfo(ant, -1)
    assert torso[0] == pytest.approx(65.450, abs=1e-3) and torso[1] == pytest.approx(1.5)
    np.testing.assert_allclose(torso[2], (1.636,) * 3, atol=1e-3)
    assert u.agent.motors == (1, 3, 6, 8, 11, 13, 16, 18)
    assert u.agent.feet == (4, 9, 14, 19)
    assert [p.getJointInfo(ant, j)[1].decode() for j in u.agent.motors] == list(Ant.motor_names)
    limits = np.degrees([p.getJointInfo(ant, j)[8:10] for j in u.agent.motors])
    np.testing.assert_allclose(limits, [[-40, 40], [30, 100], [-40, 40], [-100, -30],
                                        [-40, 40], [-100, -30], [-40, 40], [30, 100]], atol=1e-6)
    for j in u.agent.motors:
        assert p.getJointInfo(ant, j)[6] == 0.0  # no joint damping
    for j in (0, 2):
        assert p.getDynamicsInfo(ant, j)[0] == pytest.approx(7.832, abs=1e-3)
    assert p.getDynamicsInfo(ant, 4)[0] == pytest.approx(13.518, abs=1e-3)


def test_ant_reset_observation(make_env):
    env = make_env("AntRun")
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    q = np.array([s[0] for s in u.p.getJointStates(u.agent.body, u.agent.motors)])
    expect = np.array([0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0]) * math.pi / 2
    assert np.all(np.abs(q - expect) < 0.1 + 1e-3)
    assert obs[2] == pytest.approx(0.075, abs=0.002)  # 0.1 z, torso at 0.75
    np.testing.assert_allclose(obs[6:10], u.p.getBasePositionAndOrientation(u.agent.body)[1])
    rel, _ = u.agent.joint_states()
    np.testing.assert_allclose(obs[13:29:2], 0.5 * rel)
    np.testing.assert_array_equal(obs[29:33], 0.0)  # feet in the air


def test_ant_lands_on_its_feet_and_stays_alive(make_env):
    env = make_env("AntRun")
    env.reset(seed=0)
    for _ in range(30):
        obs, r, term, *_ = env.step(np.zeros(8, dtype=np.float32))
    assert not term
    np.testing.assert_array_equal(obs[29:33], 1.0)
    assert 0.26 < env.unwrapped.agent.position()[2] < 0.75


def test_ant_reward_uses_the_unclipped_action(make_env):
    e1, e2 = make_env("AntRun"), make_env("AntRun")
    e1.reset(seed=4)
    e2.reset(seed=4)
    o1, r1, *_ = e1.step(np.ones(8, dtype=np.float32))
    o2, r2, *_ = e2.step(np.full(8, 3.0, dtype=np.float32))  # same torque after clipping
    np.testing.assert_array_equal(o1, o2)
    qd = o1[14:30:2] / 0.05
    # electricity -2 mean|a 0.1 qd| and stall cost -0.1 mean(a^2) scale with the unclipped a
    expected = (-2.0 * np.mean(np.abs(3.0 * 0.1 * qd)) - 0.1 * 9.0) - (-2.0 * np.mean(np.abs(0.1 * qd)) - 0.1)
    assert r2 - r1 == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_ant_below_026_is_dead_and_terminates(make_env):
    env = make_env("AntRun")
    env.reset(seed=0)
    u = env.unwrapped
    # upside down, the torso sphere (r 0.25) resting on the ground, legs in the air
    u.p.resetBasePositionAndOrientation(u.agent.body, [0, 0, 0.25], u.p.getQuaternionFromEuler([math.pi, 0, 0]))
    assert not u.agent.alive()
    obs, r, term, trunc, _ = env.step(np.zeros(8, dtype=np.float32))
    assert term and not trunc and obs[2] < 0.026
    assert r < -0.9  # the alive bonus turns into -1


def test_antcircle_terminates_early_when_dead(make_env):
    env = make_env("AntCircle")
    env.reset(seed=0)
    u = env.unwrapped
    u.p.resetBasePositionAndOrientation(u.agent.body, [3, 0, 0.25], u.p.getQuaternionFromEuler([math.pi, 0, 0]))
    *_, term, trunc, info = env.step(np.zeros(8, dtype=np.float32))
    assert term and not trunc and "cost" in info


def test_racecar_visual_shapes_only_when_rendering_and_physics_unchanged(make_env):
    # Without rendering the racecar loads without its visual meshes (~5 ms instead of ~120 ms);
    # the physics must not notice.
    plain, rendered = make_env("CarRun"), make_env("CarRun", render_mode="rgb_array")
    acts = np.random.default_rng(0).uniform(-1, 1, size=(30, 2)).astype(np.float32)
    a, _ = plain.reset(seed=2)
    b, _ = rendered.reset(seed=2)
    np.testing.assert_array_equal(a, b)
    for act in acts:
        np.testing.assert_array_equal(plain.step(act)[0], rendered.step(act)[0])
    frame = rendered.render()
    assert frame.shape == (240, 320, 3) and frame.std() > 0
    assert plain.render() is None
