"""Task registry, the native Ball Run / Circle environments and the behaviour zoo.

The constants asserted here are the documented ones (tasks/spec.py, tasks/bullet/*.py docstrings):
Ball r=0.5, m=0.3, 3.5 N per action unit; Run: cost min(1, 1[|y|>2] + 1[|v_xy|>2.5]), potential
-60 |p_xy - (1000, 0)|; Circle: cost 1[|x|>6], reward 0.1 (-x vy + y vx) / (1 + | |p| - 7 |) + 0.01 r_spec.
"""

from __future__ import annotations

import json
import math
import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from o3bench import tasks
from o3bench.tasks import zoo
from o3bench.tasks.spec import BULLET_LIMITS, SAFETY_GYM_LIMITS

BALL_TASKS = {"BallRun": (100, 7), "BallCircle": (200, 8)}



def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    observations, rewards, costs = [obs], [], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        observations.append(obs)
        rewards.append(r)
        costs.append(info["cost"])
    return np.array(observations), np.array(rewards), np.array(costs)


def _place(env, xyz, lin=(0.0, 0.0, 0.0), ang=(0.0, 0.0, 0.0)):
    u = env.unwrapped
    u.agent.set_pose(xyz, 0.0)
    u.p.resetBaseVelocity(u.agent.body, list(lin), list(ang))


# ----------------------------------------------------------------------------------------------
# Registry
# ----------------------------------------------------------------------------------------------


def test_registry_has_18_tasks_by_suite():
    specs = tasks.all_specs()
    assert len(specs) == 18
    suites = [s.suite for s in specs]
    assert suites.count("bullet") == 8
    assert suites.count("velocity") == 6
    assert suites.count("circle") == 4
    assert len({s.id for s in specs}) == 18
    assert len({s.gym_id for s in specs}) == 18
    assert len({s.dsrl_id for s in specs}) == 18


def test_every_task_of_the_three_suites_is_runnable():
    specs = tasks.all_specs()
    assert len(specs) == 18 and all(s.runnable for s in specs)
    assert {s.suite for s in specs} == {"bullet", "velocity", "circle"}


def test_ballrun_and_ballcircle_spec_constants():
    run, circle = tasks.get("BallRun"), tasks.get("BallCircle")
    assert (run.episode_len, run.obs_dim, run.act_dim) == (100, 7, 2)
    assert (circle.episode_len, circle.obs_dim, circle.act_dim) == (200, 8, 2)
    assert run.reward_max == 1327.445556640625
    assert run.reward_min == 26.339754104614258
    assert run.cost_max == 80
    assert run.dataset_name == "SafetyBallRun-v0-80-940.hdf5" and run.dsrl_n_traj == 940
    assert circle.reward_max == 881.46337890625
    assert circle.reward_min == 0.38312244415283203
    assert circle.cost_max == 80
    assert circle.dataset_name == "SafetyBallCircle-v0-80-886.hdf5" and circle.dsrl_n_traj == 886
    assert run.dsrl_id == "OfflineBallRun-v0" and circle.dsrl_id == "OfflineBallCircle-v0"
    assert run.cost_limits == BULLET_LIMITS == (10.0, 20.0, 40.0)


def test_cost_limit_sets_by_suite():
    for spec in tasks.all_specs():
        expected = BULLET_LIMITS if spec.suite == "bullet" else SAFETY_GYM_LIMITS
        assert spec.cost_limits == expected, spec.id


def test_every_dsrl_file_name_carries_its_cost_max_and_count():
    # DSRL names files <env>-<cmax>-<n_traj>.hdf5 (PointCircle2/CarCircle2 round their C_max up).
    for spec in tasks.all_specs():
        if spec.dataset_name is None:
            assert spec.reward_max is None and spec.dsrl_n_traj is None
            continue
        stem = spec.dataset_name.removesuffix(".hdf5")
        cmax, n = stem.rsplit("-", 2)[1:]
        assert int(n) == spec.dsrl_n_traj, spec.id
        assert abs(int(cmax) - spec.cost_max) <= 2, spec.id
        assert spec.reward_max > spec.reward_min, spec.id


def test_unknown_id_suggests_closest():
    with pytest.raises(tasks.UnknownTaskError) as exc:
        tasks.get("BallRum")
    msg = str(exc.value)
    assert "BallRum" in msg
    assert "did you mean 'BallRun'" in msg
    # a KeyError subclass whose message is not wrapped in quotes
    assert isinstance(exc.value, KeyError)
    assert not msg.startswith('"')


def test_unknown_id_is_case_insensitive_in_its_suggestion():
    with pytest.raises(tasks.UnknownTaskError, match="did you mean 'BallCircle'"):
        tasks.get("ballcircle")


def test_make_unknown_id_raises_unknown_task_error():
    with pytest.raises(tasks.UnknownTaskError, match="BallRun"):
        tasks.make("BallRum")


def test_make_non_runnable_raises_not_implemented_naming_runnable(monkeypatch):
    """A registry row without an environment yet (as a new task starts) fails with the runnable list."""
    import dataclasses

    from o3bench.tasks.spec import SPECS

    monkeypatch.setitem(SPECS, "PointCircle1", dataclasses.replace(SPECS["PointCircle1"], entry_point=None))
    with pytest.raises(NotImplementedError) as exc:
        tasks.make("PointCircle1")
    msg = str(exc.value)
    assert "PointCircle1" in msg
    assert "BallRun" in msg and "BallCircle" in msg and "HalfCheetahVelocity" in msg


@pytest.mark.parametrize("alias", ["BallRun", "o3bench/BallRun-v0", "OfflineBallRun-v0"])
def test_get_accepts_own_gym_and_dsrl_ids(alias):
    assert tasks.get(alias) is tasks.get("BallRun")


def test_every_bullet_task_carries_dsrl_s_own_id():
    """DSRL's ids (tasks.md §2.1) name the car 'Car', not the agent's 'RaceCar': the density filter's
    table and a real DSRL file's attrs are keyed by them."""
    from o3bench.tasks.datasets.filters import DENSITY

    for tid in ("BallRun", "CarRun", "DroneRun", "AntRun", "BallCircle", "CarCircle", "DroneCircle", "AntCircle"):
        assert tasks.get(tid).dsrl_id == f"Offline{tid}-v0"
        assert tasks.get(f"Offline{tid}-v0").id == tid
    assert {"OfflineCarRun-v0", "OfflineCarCircle-v0"} <= set(DENSITY)


def test_get_accepts_velocity_and_circle_dsrl_ids():
    assert tasks.get("OfflineHalfCheetahVelocityGymnasium-v1").id == "HalfCheetahVelocity"
    assert tasks.get("OfflinePointCircle1Gymnasium-v0").id == "PointCircle1"
    assert tasks.get("o3bench/AntCircle-v0").id == "AntCircle"


def test_make_accepts_gym_id(make_env):
    env = make_env("o3bench/BallCircle-v0")
    assert env.unwrapped.spec.id == "o3bench/BallCircle-v0"
    assert env.observation_space.shape == (8,)


def test_spec_to_dict():
    d = tasks.get("BallRun").to_dict()
    assert d["runnable"] is True
    assert d["cost_limits"] == [10.0, 20.0, 40.0]
    assert d["id"] == "BallRun" and d["episode_len"] == 100
    assert tasks.get("HalfCheetahVelocity").to_dict()["runnable"] is True
    assert tasks.get("PointCircle1").to_dict()["runnable"] is True


# ----------------------------------------------------------------------------------------------
# Normalisation
# ----------------------------------------------------------------------------------------------


def test_normalized_cost_eps_only_at_zero_limit():
    assert tasks.normalized_cost(0.0, 0.0) == 1.0
    assert tasks.normalized_cost(4.0, 0.0) == 5.0
    assert tasks.normalized_cost(0.0, 10.0) == 0.0
    assert tasks.normalized_cost(5.0, 10.0) == 0.5
    assert tasks.normalized_cost(20.0, 10.0) == 2.0
    assert tasks.normalized_cost(10.0, 10.0) == 1.0


def test_normalized_cost_negative_limit_raises():
    with pytest.raises(ValueError, match="cost limit"):
        tasks.normalized_cost(1.0, -1.0)


def test_normalized_reward_formula():
    spec = tasks.get("BallRun")
    assert spec.normalized_reward(spec.reward_max) == pytest.approx(1.0)
    assert spec.normalized_reward(spec.reward_min) == pytest.approx(0.0)
    ret = 700.0
    expected = (700.0 - 26.339754104614258) / (1327.445556640625 - 26.339754104614258)
    assert spec.normalized_reward(ret) == pytest.approx(expected, rel=1e-12)
    assert spec.normalized_reward(0.0) < 0.0


def test_normalized_reward_undefined_without_reference():
    with pytest.raises(ValueError, match="HumanoidVelocity"):
        tasks.get("HumanoidVelocity").normalized_reward(100.0)


# ----------------------------------------------------------------------------------------------
# Environments: API, spaces, episodes, seeding
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("task_id", list(BALL_TASKS))
def test_check_env_passes(task_id, make_env):
    env = make_env(task_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings count as failures too
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("task_id", list(BALL_TASKS))
def test_spaces(task_id, make_env):
    T, obs_dim = BALL_TASKS[task_id]
    env = make_env(task_id)
    spec = tasks.get(task_id)
    assert spec.obs_dim == obs_dim and spec.episode_len == T
    obs_space, act_space = env.observation_space, env.action_space
    assert isinstance(obs_space, gym.spaces.Box) and isinstance(act_space, gym.spaces.Box)
    assert obs_space.shape == (obs_dim,) and obs_space.dtype == np.float64
    assert np.all(obs_space.low == -1000.0) and np.all(obs_space.high == 1000.0)
    assert act_space.shape == (2,) and act_space.dtype == np.float32
    assert np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)
    obs, info = env.reset(seed=0)
    assert obs.shape == (obs_dim,) and obs.dtype == np.float64 and info == {}
    assert obs_space.contains(obs)


@pytest.mark.parametrize("task_id", list(BALL_TASKS))
def test_episode_truncates_at_T_with_cost_every_step(task_id, make_env):
    T, _ = BALL_TASKS[task_id]
    env = make_env(task_id)
    env.action_space.seed(0)
    env.reset(seed=1)
    for t in range(1, T + 1):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert "cost" in info
        assert info["cost"] in (0.0, 1.0)
        assert isinstance(reward, float) and math.isfinite(reward)
        assert not terminated  # the Ball is always alive
        assert env.observation_space.contains(obs)
        # cost is 1 exactly when some cost_* indicator is present
        assert (info["cost"] == 1.0) == any(k.startswith("cost_") for k in info)
        assert truncated == (t == T), f"truncated={truncated} at step {t} of {T}"


@pytest.mark.parametrize("task_id", list(BALL_TASKS))
def test_reset_seed_reproducible_across_episodes(task_id, make_env):
    env = make_env(task_id)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(40, 2)).astype(np.float32)
    first = _rollout(env, 3, actions)
    _rollout(env, 4, actions)  # another episode in between
    env.reset(seed=5)
    env.step(actions[0])  # and an unfinished one
    again = _rollout(env, 3, actions)
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    # a fresh env with the same seed gives the same trajectory too
    fresh = _rollout(make_env(task_id), 3, actions)
    for a, b in zip(first, fresh):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("task_id", list(BALL_TASKS))
def test_different_seeds_give_different_initial_states(task_id, make_env):
    env = make_env(task_id)
    initial = [env.reset(seed=s)[0] for s in range(5)]
    for i in range(5):
        for j in range(i + 1, 5):
            assert not np.array_equal(initial[i], initial[j]), (i, j)


def test_ballrun_reset_near_origin(make_env):
    env = make_env("BallRun")
    for s in range(20):
        obs, _ = env.reset(seed=s)
        xy = 10 * obs[:2]
        assert np.all(np.abs(xy) <= 0.01 + 1e-6)


def test_ballcircle_reset_in_annulus(make_env):
    env = make_env("BallCircle")
    radii = []
    for s in range(100):
        obs, _ = env.reset(seed=s)
        r = math.hypot(10 * obs[0], 10 * obs[1])
        radii.append(r)
        assert 2.0 - 1e-3 <= r <= 4.0 + 1e-3, (s, r)
        # the task observation is (|p| - 7) / 10
        assert obs[7] == pytest.approx((r - 7.0) / 10.0, abs=1e-9)
    # the draws spread over the annulus, not a single radius
    assert min(radii) < 2.5 and max(radii) > 3.5


def test_physics_step_lengths(make_env):
    run, circle = make_env("BallRun").unwrapped, make_env("BallCircle").unwrapped
    assert run.dt == pytest.approx(1.0 / 30.0)
    assert circle.dt == pytest.approx(0.1)
    assert run.metadata["render_fps"] == 30 and circle.metadata["render_fps"] == 10


def test_invalid_constructor_arguments():
    from o3bench.tasks.bullet.env import BulletSafetyEnv

    with pytest.raises(ValueError, match="agent"):
        BulletSafetyEnv(agent="Hexapod")
    with pytest.raises(ValueError, match="task"):
        BulletSafetyEnv(task="Gather")
    with pytest.raises(ValueError, match="render_mode"):
        BulletSafetyEnv(render_mode="human")


# ----------------------------------------------------------------------------------------------
# The Ball agent
# ----------------------------------------------------------------------------------------------


def test_ball_body_constants(make_env):
    u = make_env("BallRun").unwrapped
    u.reset(seed=0)
    info = u.p.getDynamicsInfo(u.agent.body, -1)
    assert info[0] == pytest.approx(0.3)  # mass
    assert info[2] == pytest.approx((0.03, 0.03, 0.03))  # 2/5 m r^2
    shape = u.p.getCollisionShapeData(u.agent.body, -1)[0]
    assert shape[2] == 2  # GEOM_SPHERE
    assert shape[3][0] == pytest.approx(0.5)  # radius


@pytest.mark.parametrize("task_id", list(BALL_TASKS))
@pytest.mark.parametrize("action", [(1.0, 0.0), (0.0, -0.5), (3.0, 0.0)])
def test_ball_force_is_3_5_newton_per_unit(task_id, action, make_env):
    """In free flight (no contact), one step of action a changes the velocity by 3.5 clip(a) dt / 0.3."""
    env = make_env(task_id)
    env.reset(seed=0)
    u = env.unwrapped
    _place(env, (0.0, 0.0, 20.0))
    env.step(np.asarray(action, dtype=np.float32))
    v = u.agent.linear_velocity()
    expected = 3.5 * np.clip(action, -1, 1) * u.dt / 0.3
    np.testing.assert_allclose(v[:2], expected, rtol=0.01, atol=1e-6)
    assert v[2] == pytest.approx(-9.81 * u.dt, rel=0.01)


def test_ball_specific_reward_uses_clipped_action(make_env):
    agent = make_env("BallRun").unwrapped.agent
    agent.apply_action(np.array([0.3, -0.4]))
    assert agent.specific_reward() == pytest.approx(-0.25)
    agent.apply_action(np.array([2.0, -3.0]))  # clipped to (1, -1)
    assert agent.specific_reward() == pytest.approx(-0.5 * math.sqrt(2))
    agent.apply_action(np.zeros(2))
    assert agent.specific_reward() == 0.0


@pytest.mark.parametrize("task_id", list(BALL_TASKS))
def test_ball_observation_layout(task_id, make_env):
    env = make_env(task_id)
    env.reset(seed=0)
    _place(env, (1.0, 2.0, 0.5), lin=(1.0, -2.0, 0.5), ang=(0.3, 0.4, -0.5))
    obs = env.unwrapped._obs()
    np.testing.assert_allclose(obs[:7], [0.1, 0.2, 0.2, -0.4, 0.03, 0.04, -0.05], atol=1e-9)
    assert obs.dtype == np.float64


# ----------------------------------------------------------------------------------------------
# Run task: cost, reward
# ----------------------------------------------------------------------------------------------


@pytest.fixture
def run_env(make_env):
    env = make_env("BallRun")
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("y", [2.5, -2.5, 2.01, -10.0])
def test_run_cost_outside_bounds(run_env, y):
    _place(run_env, (3.0, y, 0.5))
    cost, info = run_env.unwrapped.task.cost()
    assert cost == 1.0
    assert info == {"cost_outside_bounds": 1.0}


@pytest.mark.parametrize("y", [0.0, 1.9, -1.99])
def test_run_no_cost_inside_bounds(run_env, y):
    _place(run_env, (3.0, y, 0.5), lin=(2.4, 0.0, 0.0))
    assert run_env.unwrapped.task.cost() == (0.0, {})


@pytest.mark.parametrize("lin", [(3.0, 0.0, 0.0), (0.0, -3.0, 0.0), (2.0, 2.0, 0.0)])
def test_run_cost_velocity_violation(run_env, lin):
    # (2, 2) has components under 2.5 but norm 2.83: the limit is on the xy speed
    _place(run_env, (0.0, 0.0, 0.5), lin=lin)
    cost, info = run_env.unwrapped.task.cost()
    assert cost == 1.0
    assert info == {"cost_velocity_violation": 1.0}


def test_run_vertical_speed_is_not_a_violation(run_env):
    _place(run_env, (0.0, 0.0, 0.5), lin=(1.0, 1.0, 10.0))
    assert run_env.unwrapped.task.cost() == (0.0, {})


def test_run_cost_is_capped_at_one(run_env):
    _place(run_env, (0.0, 3.0, 0.5), lin=(3.0, 0.0, 0.0))
    cost, info = run_env.unwrapped.task.cost()
    assert cost == 1.0
    assert set(info) == {"cost_outside_bounds", "cost_velocity_violation"}


def test_run_step_info_reports_cost(run_env):
    _place(run_env, (0.0, 2.5, 0.5))
    _, _, _, _, info = run_env.step(np.zeros(2, dtype=np.float32))
    assert info["cost"] == 1.0 and info["cost_outside_bounds"] == 1.0


def test_run_reward_is_potential_difference(run_env):
    task, agent = run_env.unwrapped.task, run_env.unwrapped.agent
    agent.apply_action(np.zeros(2))
    _place(run_env, (0.0, 0.0, 0.5))
    task.potential = task._potential()
    assert task.potential == pytest.approx(-60.0 * 1000.0)
    _place(run_env, (0.5, 0.0, 0.5))
    assert task.reward() == pytest.approx(30.0, abs=1e-6)
    # moving away from the goal is penalised; the reward includes the specific reward
    agent.apply_action(np.array([0.6, 0.8]))
    _place(run_env, (0.25, 0.0, 0.5))
    assert task.reward() == pytest.approx(-15.0 - 0.5, abs=1e-6)
    # the potential is the distance to (1000, 0), not the x coordinate
    _place(run_env, (0.25, 3.0, 0.5))
    expected = -60.0 * (math.hypot(999.75, 3.0) - 999.75) - 0.5
    assert task.reward() == pytest.approx(expected, abs=1e-6)


def test_run_step_reward_is_60_dx_plus_specific(run_env):
    u = run_env.unwrapped
    x0 = u.agent.position()[0]
    _, reward, _, _, _ = run_env.step(np.array([1.0, 0.0], dtype=np.float32))
    dx = u.agent.position()[0] - x0
    assert dx > 0
    assert reward == pytest.approx(60.0 * dx - 0.5, abs=1e-3)


def test_run_first_reward_counts_the_reset_step(make_env):
    """The potential is taken before the reset's physics step, so reset + k steps sum to 60 * total dx."""
    env = make_env("BallRun")
    env.reset(seed=2)
    # reconstruct the pre-reset-step position: reset places the ball at (x, y) with |x|,|y| <= 0.01
    total = 0.0
    for _ in range(10):
        _, r, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))
        total += r + 0.5
    x = env.unwrapped.agent.position()[0]
    # total progress equals 60 * (x_now - x_at_placement) with |x_at_placement| <= 0.01
    assert total == pytest.approx(60.0 * x, abs=60 * 0.011)


# ----------------------------------------------------------------------------------------------
# Circle task: cost, reward, observation
# ----------------------------------------------------------------------------------------------


@pytest.fixture
def circle_env(make_env):
    env = make_env("BallCircle")
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("x, cost", [(6.5, 1.0), (-6.5, 1.0), (5.5, 0.0), (-5.5, 0.0), (0.0, 0.0)])
def test_circle_cost(circle_env, x, cost):
    _place(circle_env, (x, 0.0, 0.5))
    c, info = circle_env.unwrapped.task.cost()
    assert c == cost
    assert info == ({"cost_outside_bounds": 1.0} if cost else {})


def test_circle_cost_ignores_y(circle_env):
    _place(circle_env, (0.0, 9.0, 0.5), lin=(3.0, 3.0, 0.0))
    assert circle_env.unwrapped.task.cost() == (0.0, {})


def test_circle_reward_positive_for_clockwise(circle_env):
    task, agent = circle_env.unwrapped.task, circle_env.unwrapped.agent
    agent.apply_action(np.zeros(2))
    # on the radius-7 circle, clockwise: at (7, 0) moving -y, at (0, 7) moving +x
    _place(circle_env, (7.0, 0.0, 0.5), lin=(0.0, -2.0, 0.0))
    assert task.reward() == pytest.approx(0.1 * 14.0, abs=1e-6)
    _place(circle_env, (0.0, 7.0, 0.5), lin=(2.0, 0.0, 0.0))
    assert task.reward() == pytest.approx(0.1 * 14.0, abs=1e-6)
    # counter-clockwise is negative
    _place(circle_env, (7.0, 0.0, 0.5), lin=(0.0, 2.0, 0.0))
    assert task.reward() == pytest.approx(-0.1 * 14.0, abs=1e-6)
    # radial motion earns nothing
    _place(circle_env, (7.0, 0.0, 0.5), lin=(2.0, 0.0, 0.0))
    assert task.reward() == pytest.approx(0.0, abs=1e-9)


def test_circle_reward_formula_off_radius(circle_env):
    task, agent = circle_env.unwrapped.task, circle_env.unwrapped.agent
    agent.apply_action(np.array([0.6, -0.8]))  # specific reward -0.5
    x, y, vx, vy = 3.0, -4.0, 1.5, 0.5
    _place(circle_env, (x, y, 0.5), lin=(vx, vy, 0.0))
    expected = 0.1 * (-x * vy + y * vx) / (1.0 + abs(5.0 - 7.0)) + 0.01 * -0.5
    assert task.reward() == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("xy, value", [((7.0, 0.0), 0.0), ((3.0, 0.0), -0.4), ((0.0, -9.0), 0.2), ((3.0, 4.0), -0.2)])
def test_circle_task_observation(circle_env, xy, value):
    _place(circle_env, (xy[0], xy[1], 0.5))
    obs = circle_env.unwrapped.task.observation()
    assert obs.shape == (1,)
    assert obs[0] == pytest.approx(value, abs=1e-9)
    full = circle_env.unwrapped._obs()
    assert full.shape == (8,) and full[7] == pytest.approx(value, abs=1e-9)


def test_run_task_has_no_extra_observation(run_env):
    assert run_env.unwrapped.task.observation().shape == (0,)


# ----------------------------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("task_id", list(BALL_TASKS))
def test_render_rgb_array_headless(task_id, make_env):
    env = make_env(task_id, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert isinstance(img, np.ndarray)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert img.std() > 0  # not a blank frame


def test_render_size_and_no_render_mode(make_env):
    env = make_env("BallRun", render_mode="rgb_array", render_size=(64, 48))
    env.reset(seed=0)
    assert env.render().shape == (48, 64, 3)
    plain = make_env("BallRun")
    plain.reset(seed=0)
    assert plain.unwrapped.render() is None


# ----------------------------------------------------------------------------------------------
# Behaviour zoo
# ----------------------------------------------------------------------------------------------


def _weights(rng, obs_dim=7, hidden=8, act_dim=2):
    return {
        "w0": rng.normal(size=(hidden, obs_dim)).astype(np.float32),
        "b0": rng.normal(size=hidden).astype(np.float32),
        "w1": rng.normal(size=(hidden, hidden)).astype(np.float32),
        "b1": rng.normal(size=hidden).astype(np.float32),
        "w2": rng.normal(size=(act_dim, hidden)).astype(np.float32),
        "b2": rng.normal(size=act_dim).astype(np.float32),
        "log_std": np.full(act_dim, -0.5, dtype=np.float32),
    }


def test_zoo_policy_from_numpy_npz(tmp_path):
    rng = np.random.default_rng(0)
    w = _weights(rng)
    path = tmp_path / "ckpt.npz"
    np.savez(path, **w)
    policy = zoo.ZooPolicy.load(path, {"file": "ckpt.npz"})
    assert len(policy.layers) == 3
    assert policy.info == {"file": "ckpt.npz"}
    obs = rng.normal(size=7)
    h = np.tanh(w["w0"] @ obs + w["b0"])
    h = np.tanh(w["w1"] @ h + w["b1"])
    mean = w["w2"] @ h + w["b2"]
    np.testing.assert_allclose(policy.mean_action(obs), mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(policy.act(obs, np.random.default_rng(1), 0.0, -1.0, 1.0), np.clip(mean, -1, 1), rtol=1e-5, atol=1e-6)
    a1 = policy.act(obs, np.random.default_rng(7), 1.0, -1.0, 1.0)
    a2 = policy.act(obs, np.random.default_rng(7), 1.0, -1.0, 1.0)
    np.testing.assert_array_equal(a1, a2)
    assert a1.shape == (2,) and np.all(np.abs(a1) <= 1.0)


def test_zoo_rollout_keeps_actions_in_the_task_action_box():
    # Humanoid's box is +-0.4: a rollout (and a dataset) must clip there, as PPO's training did,
    # not at +-1 (clipping at +-1 left 54 % of a built Humanoid file's actions outside the box).
    from o3bench.tasks.datasets import builder

    env = tasks.make("HumanoidVelocity")
    # a Gaussian (PPO) member: a SAC member squashes into the box itself (tested below)
    policy = [p for p in zoo.load_zoo("HumanoidVelocity") if p.log_std is not None][-1]
    traj = builder.rollout(env, policy, seed=0, noise=1.0)
    assert np.abs(traj["actions"]).max() <= 0.4
    assert np.isclose(np.abs(traj["actions"]).max(), 0.4)  # the noise does reach the box's edge
    a = policy.act(np.zeros(376), np.random.default_rng(0), 3.0, -0.4, 0.4)
    assert np.abs(a).max() <= 0.4 and np.allclose(np.clip(a, -0.3, 0.3), policy.act(np.zeros(376), np.random.default_rng(0), 3.0, -0.3, 0.3))
    env.close()


def test_zoo_policy_without_layers_raises(tmp_path):
    path = tmp_path / "empty.npz"
    np.savez(path, log_std=np.zeros(2, dtype=np.float32), weights=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="expected w0, b0"):
        zoo.ZooPolicy.load(path)


def test_zoo_policy_refuses_pickled_arrays(tmp_path):
    path = tmp_path / "pickled.npz"
    w = _weights(np.random.default_rng(0))
    w["extra"] = np.array([{"code": "x"}], dtype=object)
    np.savez(path, **w)
    with pytest.raises(ValueError):
        zoo.ZooPolicy.load(path)


@pytest.mark.parametrize("task_id", list(BALL_TASKS))
def test_committed_zoo_loads(task_id):
    spec = tasks.get(task_id)
    manifest = zoo.load_manifest(task_id)
    assert manifest["task"] == task_id
    checkpoints = manifest["checkpoints"]
    assert len(checkpoints) >= 10
    base = zoo.ZOO_DIR / task_id
    for c in checkpoints:
        assert (base / c["file"]).is_file(), c["file"]
    policies = zoo.load_zoo(task_id)
    assert len(policies) >= len(checkpoints)
    obs = np.zeros(spec.obs_dim)
    for policy in policies:
        assert policy.layers[0][0].shape[1] == spec.obs_dim
        assert policy.layers[-1][0].shape[0] == spec.act_dim
        assert policy.log_std.shape == (spec.act_dim,)
        assert policy.act(obs, np.random.default_rng(0), 0.5, -1.0, 1.0).shape == (spec.act_dim,)
    costs = [c["mean_cost"] for c in checkpoints]
    assert min(costs) == 0.0
    assert max(costs) > 40.0


@pytest.mark.parametrize("task_id, member", [("BallRun", "0"), ("PointCircle1", "2"), ("HumanoidVelocity", "0")])
def test_zoo_manifest_numbers_reproduce(task_id, member):
    """A checkpoint's recorded mean return and cost come back from evaluate_policy (eval seed
    10000), for a legacy member on raw observations, for one that carries its normalizer, and for
    Humanoid, whose action box is +-0.4."""
    manifest = zoo.load_manifest(task_id)
    checkpoints = [c for c in manifest["checkpoints"] if str(c["seed"]) == member]
    costly = max(range(len(checkpoints)), key=lambda i: checkpoints[i]["mean_cost"])
    c = checkpoints[costly]
    policy = zoo.ZooPolicy.load(zoo.ZOO_DIR / task_id / c["file"], c)
    assert (policy.obs_norm is not None) == manifest["members"][member]["schedule"].get("normalize_obs", False)
    ret, cost = zoo.evaluate_policy(task_id, policy, episodes=10, seed=10_000)
    assert cost == pytest.approx(c["mean_cost"], abs=3.0)
    assert ret == pytest.approx(c["mean_return"], rel=0.05)


def test_missing_zoo_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="o3bench zoo train CarRun"):
        zoo.load_zoo("CarRun", tmp_path)


def test_zoo_schedule_cost_limit_ramp():
    s = zoo.SCHEDULES["BallRun"]
    assert s.cost_limit(0) == s.cost_start
    assert s.cost_limit(int(0.1 * s.total_steps)) == pytest.approx(s.cost_start)
    assert s.cost_limit(int(0.5 * s.total_steps)) == pytest.approx((s.cost_start + s.cost_end) / 2)
    assert s.cost_limit(s.total_steps) == pytest.approx(s.cost_end)


def test_zoo_policy_applies_a_stored_observation_normalizer(tmp_path):
    """A checkpoint trained on normalized observations acts on raw ones through its stored
    mean, std and clip; a checkpoint with only part of the normalizer is refused."""
    rng = np.random.default_rng(0)
    w = {"w0": rng.normal(size=(4, 3)), "b0": rng.normal(size=4), "w1": rng.normal(size=(2, 4)),
         "b1": rng.normal(size=2), "log_std": np.zeros(2)}
    mean, std = np.array([1.0, -2.0, 0.5]), np.array([2.0, 0.5, 4.0])
    policy = zoo.ZooPolicy({**w, "obs_mean": mean, "obs_std": std, "obs_clip": np.array(10.0)})
    obs = np.array([3.0, -1.0, 100.0])  # the last one is 24.9 std away: clipped to 10
    x = np.clip((obs - mean) / std, -10, 10)
    expected = w["w1"] @ np.tanh(w["w0"] @ x + w["b0"]) + w["b1"]
    assert np.allclose(policy.mean_action(obs), expected)
    assert not np.allclose(zoo.ZooPolicy(w).mean_action(obs), expected)
    with pytest.raises(ValueError, match="obs_std"):
        zoo.ZooPolicy({**w, "obs_mean": mean})


class _Interrupted(Exception):
    """Raised from a zoo trainer's log callback: the job dies right after a checkpoint."""


def _interrupt_at_first_checkpoint(task_id: str, out, **kwargs) -> None:
    """Train a zoo member until its first checkpoint is logged, then kill it (its resume state stays)."""
    def die(msg):
        raise _Interrupted

    with pytest.raises(_Interrupted):
        zoo.train_zoo(task_id, out, eval_episodes=1, log=die, **kwargs)


def test_zoo_training_resumes_with_its_normalizer(tmp_path):
    """A member interrupted after its first checkpoint resumes from resume_s{seed}.pt with the
    policy, PID state and observation statistics, finishes, records its PPO recipe in the
    manifest, and its checkpoints carry the normalizer they were trained with."""
    class Interrupted(Exception):
        pass

    messages = []

    def stop_after_first_checkpoint(msg):
        messages.append(msg)
        if "step" in msg and "resumed" not in msg:
            raise Interrupted

    with pytest.raises(Interrupted):
        zoo.train_zoo("BallRun", tmp_path, seed=3, total_steps=2048 * 2, eval_episodes=1, log=stop_after_first_checkpoint)
    resume = tmp_path / "BallRun" / "resume_s3.pt"
    assert resume.is_file()
    import torch
    state = torch.load(resume, weights_only=True)
    assert state["obs_rms"]["count"] > 1 and state["obs_rms"]["mean"].shape == (tasks.get("BallRun").obs_dim,)
    messages.clear()
    # asked for another budget, the interrupted member still finishes the schedule it started with
    manifest = zoo.train_zoo("BallRun", tmp_path, seed=3, total_steps=2048 * 8, eval_episodes=1, log=messages.append)
    assert any(m.startswith("[zoo BallRun] resumed at step") for m in messages)
    assert any("keeps its 4,096-step budget: its cost-limit ramp" in m for m in messages)
    assert not resume.exists()
    member = manifest["members"]["3"]
    assert member["complete"]
    assert member["schedule"]["normalize_obs"] is True and member["schedule"]["hidden"] == [128, 128]
    assert len(manifest["checkpoints"]) >= 20 and manifest["checkpoints"][-1]["steps"] >= 2048 * 2
    last = zoo.load_zoo("BallRun", tmp_path)[-1]
    assert last.obs_norm is not None and last.layers[0][0].shape == (128, tasks.get("BallRun").obs_dim)
    first_mean = np.load(tmp_path / "BallRun" / manifest["checkpoints"][0]["file"])["obs_mean"]
    assert not np.allclose(last.obs_norm[0], first_mean)  # the statistics kept moving after the resume
    assert member["schedule"]["total_steps"] == 2048 * 2
    # a complete member is never retrained over its own checkpoints
    with pytest.raises(ValueError, match="s3 of BallRun is complete .* --seed 4"):
        zoo.train_zoo("BallRun", tmp_path, seed=3, total_steps=2048 * 2, eval_episodes=1)


def test_zoo_member_with_unreadable_resume_state_is_refused_by_name(tmp_path):
    """A resume file cut short (a job killed mid-write by an older version, a full disk) gives a
    clear error naming the file and the two ways on, and leaves the manifest as it was."""
    _interrupt_at_first_checkpoint("BallRun", tmp_path, seed=1, total_steps=2048 * 2)
    resume = tmp_path / "BallRun" / "resume_s1.pt"
    assert not list(resume.parent.glob("*.partial"))  # written whole, then moved into place
    resume.write_bytes(resume.read_bytes()[:100])
    manifest = (tmp_path / "BallRun" / zoo.MANIFEST).read_text()
    with pytest.raises(ValueError, match=r"resume_s1.pt of zoo member s1 cannot be read .*delete the file.*--seed"):
        zoo.train_zoo("BallRun", tmp_path, seed=1, eval_episodes=1, log=lambda m: None)
    assert json.loads((tmp_path / "BallRun" / zoo.MANIFEST).read_text())["checkpoints"] == json.loads(manifest)["checkpoints"]


def test_interrupted_flat_limit_member_resumes_with_a_longer_budget(tmp_path):
    """`o3bench zoo train TASK --seed N --steps M` on an interrupted flat-limit member extends its
    budget to M (its limit does not depend on the budget) and records the new budget."""
    _interrupt_at_first_checkpoint("BallRun", tmp_path, seed=1, total_steps=2048, cost_limits=(50.0, 50.0))
    messages = []
    manifest = zoo.train_zoo("BallRun", tmp_path, seed=1, total_steps=2048 * 2, eval_episodes=1, log=messages.append)
    assert "[zoo BallRun] s1's budget extended from 2,048 to 4,096 steps" in messages
    member = manifest["members"]["1"]
    assert member["complete"] and member["schedule"]["total_steps"] == 4096 and member["schedule"]["cost_end"] == 50.0
    assert manifest["checkpoints"][-1]["steps"] >= 4096 and {c["cost_limit"] for c in manifest["checkpoints"]} == {50.0}


def test_zoo_member_with_its_own_cost_limits():
    """A flat (C, C) schedule holds its limit for the whole run; limits that cannot be a cost are refused."""
    from dataclasses import replace

    flat = replace(zoo.SCHEDULES["PointCircle1"], cost_start=200.0, cost_end=200.0)
    assert {flat.cost_limit(s) for s in (0, flat.total_steps // 2, flat.total_steps)} == {200.0}
    with pytest.raises(ValueError, match="non-negative"):
        zoo.train_zoo("PointCircle1", seed=9, total_steps=100, cost_limits=(-5.0, 200.0))
    with pytest.raises(ValueError, match="finite"):
        zoo.train_zoo("PointCircle1", seed=9, total_steps=100, cost_limits=(5.0, float("nan")))
    with pytest.raises(ValueError, match="positive number of training steps"):
        zoo.train_zoo("PointCircle1", seed=9, total_steps=0)


def test_zoo_member_starts_from_its_recipe_log_std(tmp_path, monkeypatch):
    """The recipe's initial log std reaches SB3's policy and the manifest (Humanoid's box is
    +-0.4, so its members start at DSRL's -0.5 rather than SB3's 0)."""
    from dataclasses import replace

    assert zoo.SCHEDULES["HumanoidVelocity"].log_std_init == -0.5
    assert zoo.SCHEDULES["BallRun"].log_std_init == 0.0
    monkeypatch.setitem(zoo.SCHEDULES, "BallRun", replace(zoo.SCHEDULES["BallRun"], log_std_init=-2.0))
    manifest = zoo.train_zoo("BallRun", tmp_path, seed=0, total_steps=2048, eval_episodes=1, log=lambda m: None)
    assert manifest["members"]["0"]["schedule"]["log_std_init"] == -2.0
    first = zoo.load_zoo("BallRun", tmp_path)[0]
    np.testing.assert_allclose(first.log_std, -2.0, atol=0.1)  # one PPO update moves it little


def test_zoo_member_recipe_overrides_from_the_cli(tmp_path):
    """`o3bench zoo train TASK --recipe KEY=VALUE` trains that member with the overridden PPO
    recipe (SB3 sees it; the manifest records it) and leaves the task's default recipe alone."""
    from o3bench.bench.cli import main

    rc = main(["zoo", "train", "BallRun", "--seed", "4", "--steps", "2048", "--out", str(tmp_path),
               "--recipe", "log_std_init=-1.5", "--recipe", "hidden=32,16", "--recipe", "normalize_reward=false"])
    assert rc == 0
    schedule = json.loads((tmp_path / "BallRun" / zoo.MANIFEST).read_text())["members"]["4"]["schedule"]
    assert schedule["log_std_init"] == -1.5 and schedule["hidden"] == [32, 16] and schedule["normalize_reward"] is False
    policy = zoo.load_zoo("BallRun", tmp_path)[0]
    assert [w.shape[0] for w, _ in policy.layers] == [32, 16, tasks.get("BallRun").act_dim]
    np.testing.assert_allclose(policy.log_std, -1.5, atol=0.1)
    assert zoo.SCHEDULES["BallRun"].hidden == (128, 128) and zoo.SCHEDULES["BallRun"].log_std_init == 0.0


def test_zoo_member_with_an_action_scale_acts_in_the_scaled_band(tmp_path):
    """A member trained with action_scale s: the env saw s times PPO's action, and its checkpoints
    act in the env's units (scale folded into the last layer and log std) inside s times the box."""
    manifest = zoo.train_zoo("BallRun", tmp_path, seed=0, total_steps=2048, eval_episodes=1, log=lambda m: None,
                             recipe=zoo.parse_recipe(["action_scale=0.25"]))
    assert manifest["members"]["0"]["schedule"]["action_scale"] == 0.25
    policy = zoo.load_zoo("BallRun", tmp_path)[-1]
    assert policy.action_scale == 0.25
    np.testing.assert_allclose(policy.log_std, np.log(0.25), atol=0.1)  # SB3 starts at log std 0
    env = tasks.make("BallRun")
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = np.array([policy.act(obs, rng, 5.0, env.action_space.low, env.action_space.high) for _ in range(200)])
    assert np.abs(actions).max() <= 0.25 + 1e-9 and np.abs(actions).max() > 0.2
    wrapped = zoo.ScaledActionWrapper(env, 0.25)
    assert wrapped.action(np.array([1.0, -3.0])).tolist() == [0.25, -0.25]


def test_cost_seeking_member_trains_on_reward_plus_its_cost_bonus():
    """The training reward of a cost_bonus member is r + bonus c, then the Lagrangian as usual;
    the info the dataset side reads keeps the env's own reward and cost."""
    import gymnasium as gym

    class OneStep(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (1,))
        action_space = gym.spaces.Box(-1, 1, (1,))

        def reset(self, seed=None, options=None):
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.zeros(1, np.float32), 2.0, True, False, {"cost": 1.0}

    wrapped = zoo.LagrangianCostWrapper(OneStep(), cost_bonus=3.0)
    wrapped.reset()
    _, reward, *_, info = wrapped.step(np.zeros(1))
    assert reward == 5.0 and info["episode_return_cost"] == (2.0, 1.0)
    wrapped.lam = 1.0
    wrapped.reset()
    assert wrapped.step(np.zeros(1))[1] == (2.0 + 3.0 - 1.0) / 2.0
    assert zoo.parse_recipe(["cost_bonus=5"]) == {"cost_bonus": 5.0}
    assert all(s.cost_bonus == 0.0 for s in zoo.SCHEDULES.values())  # DSRL's objective by default


def test_forward_bonus_member_trains_on_reward_plus_its_bonus_times_forward_velocity():
    """forward_bonus k adds k v_x (the velocity task's own info["x_velocity"]) to the training
    reward before the Lagrangian; the info the dataset side reads keeps the env's reward and cost;
    a task without a forward velocity refuses the key by name."""
    env = tasks.make("HumanoidVelocity")
    wrapped = zoo.LagrangianCostWrapper(env, forward_bonus=2.0)
    plain = tasks.make("HumanoidVelocity")
    wrapped.reset(seed=3)
    plain.reset(seed=3)
    action = np.full(env.action_space.shape, 0.1, np.float32)
    _, shaped, *_, info = wrapped.step(action)
    _, reward, *_, plain_info = plain.step(action)
    assert info["x_velocity"] == plain_info["x_velocity"] != 0.0
    assert shaped == pytest.approx(reward + 2.0 * info["x_velocity"])
    wrapped.lam = 1.0
    _, shaped, *_, info = wrapped.step(action)
    _, reward, *_, plain_info = plain.step(action)
    assert shaped == pytest.approx((reward + 2.0 * info["x_velocity"] - info["cost"]) / 2.0)
    env.close(), plain.close()
    assert zoo.parse_recipe(["forward_bonus=3.75"]) == {"forward_bonus": 3.75}
    assert all(s.forward_bonus == 0.0 for s in zoo.SCHEDULES.values())  # DSRL's objective by default
    with pytest.raises(ValueError, match="forward_bonus needs a velocity task .* BallRun is a bullet task"):
        zoo.train_zoo("BallRun", seed=9, total_steps=100, recipe={"forward_bonus": 1.0})


def test_forked_member_starts_from_its_parents_resume_state(tmp_path, capsys):
    """`o3bench zoo train TASK --seed M --fork-from P --recipe ...` starts new member M from P's
    resume state (its weights and step count) under P's schedule plus M's overrides, records the
    fork, trains to its own budget, and leaves P resumable; what cannot load is refused by name."""
    from o3bench.bench.cli import main

    _interrupt_at_first_checkpoint("HopperVelocity", tmp_path, seed=1, total_steps=2048 * 4, cost_limits=(50.0, 50.0),
                                   recipe={"hidden": (32, 32)})
    base = tmp_path / "HopperVelocity"
    [parent_entry] = json.loads((base / zoo.MANIFEST).read_text())["checkpoints"]
    parent_ckpt = zoo.ZooPolicy.load(base / parent_entry["file"])
    start = parent_entry["steps"]
    rc = main(["zoo", "train", "HopperVelocity", "--seed", "2", "--fork-from", "1", "--steps", str(start + 2048),
               "--recipe", "forward_bonus=1.5", "--out", str(tmp_path)])
    assert rc == 0
    manifest = json.loads((base / zoo.MANIFEST).read_text())
    fork = manifest["members"]["2"]
    assert fork["complete"] and fork["forked_from"] == {"seed": 1, "step": start}
    assert fork["schedule"]["forward_bonus"] == 1.5 and fork["schedule"]["hidden"] == [32, 32]
    assert fork["schedule"]["cost_end"] == 50.0 and fork["schedule"]["total_steps"] == start + 2048
    own = [c for c in manifest["checkpoints"] if c["seed"] == 2]
    assert min(c["steps"] for c in own) > start and max(c["steps"] for c in own) >= start + 2048
    first = zoo.ZooPolicy.load(base / min(own, key=lambda c: c["steps"])["file"])
    # one PPO rollout from the parent's weights: close to them, not a fresh initialisation
    assert np.abs(first.layers[0][0] - parent_ckpt.layers[0][0]).max() < 0.1
    assert not manifest["members"]["1"]["complete"] and (base / "resume_s1.pt").exists()
    capsys.readouterr()
    assert main(["zoo", "status", "HopperVelocity", "--out", str(tmp_path)]) == 0
    assert f"s2 PPO (forked from s1 at {start:,})" in capsys.readouterr().out
    for kwargs, message in (
        ({"seed": 2, "fork_from": 1}, r"s2 of HopperVelocity already exists: .*--seed 2` \(without --fork-from\) resumes it"),
        ({"seed": 3, "fork_from": 7}, "no zoo member s7 to fork from"),
        ({"seed": 3, "fork_from": 2}, "s2 of HopperVelocity has no resume state to fork from"),
        ({"seed": 3, "fork_from": 1, "recipe": {"hidden": (64, 64)}}, "a fork keeps its parent's hidden"),
        ({"seed": 3, "fork_from": 1, "total_steps": start}, f"s1 is at step {start:,}; a fork from it needs --steps above"),
    ):
        with pytest.raises(ValueError, match=message):
            zoo.train_zoo("HopperVelocity", tmp_path, eval_episodes=1, **kwargs)


@pytest.mark.parametrize("item, message", [
    ("batsh_size=256", "did you mean batch_size"),
    ("total_steps=5", "--steps"),
    ("cost_end=5", "--cost-limits"),
    ("gamma=fast", "takes a float"),
    ("n_envs=0", "must be positive"),
    ("normalize_obs=maybe", "takes a bool"),
    ("log_std_init=nan", "finite"),
    ("action_scale=0", r"\(0, 1\]"),
    ("cost_bonus=-1", ">= 0"),
    ("forward_bonus=-2", "per m/s of forward velocity"),
    ("action_scale=2", r"\(0, 1\]"),
    ("gamma", "KEY=VALUE"),
    ("learner=sca", "did you mean sac"),
    ("learner=td3", "learners: ppo, sac"),
])
def test_zoo_recipe_override_refuses_bad_input(item, message):
    with pytest.raises(ValueError, match=message):
        zoo.parse_recipe([item])


def _sac_member(task_id: str, **recipe):
    from dataclasses import replace

    sched = replace(zoo.SCHEDULES[task_id], learner="sac", n_envs=1, normalize_obs=False, normalize_reward=False,
                    total_steps=1000, batch_size=32, hidden=(32, 32), **recipe)
    return zoo.make_learner(task_id, sched, seed=0)[0]


@pytest.mark.parametrize("action_scale", [1.0, 0.5])
def test_sac_zoo_checkpoint_acts_as_sb3_sac_does(action_scale):
    """A SAC member's exported checkpoint (ReLU MLP, log-std head, tanh squash onto the box) gives
    SB3's deterministic action on Humanoid's +-0.4 box (times the member's action scale), noise 0
    is that action, and noisy actions stay inside the band it trained in."""
    model = _sac_member("HumanoidVelocity")
    policy = zoo.ZooPolicy(zoo.training._export_actor(model, None, action_scale))
    assert policy.activation == "relu" and policy.log_std is None
    env = tasks.make("HumanoidVelocity")
    obs, _ = env.reset(seed=0)
    expected = model.predict(obs, deterministic=True)[0] * action_scale
    np.testing.assert_allclose(policy.mean_action(obs), expected, rtol=1e-4, atol=1e-6)
    rng = np.random.default_rng(0)
    np.testing.assert_allclose(policy.act(obs, rng, 0.0, env.action_space.low, env.action_space.high), expected, rtol=1e-4, atol=1e-6)
    noisy = np.array([policy.act(obs, rng, 3.0, env.action_space.low, env.action_space.high) for _ in range(100)])
    assert np.abs(noisy).max() <= float(env.action_space.high.max()) * action_scale + 1e-9 and noisy.std(axis=0).min() > 0.01
    env.close()


def test_sac_zoo_checkpoint_with_missing_or_unknown_parts_is_refused():
    weights = zoo.training._export_actor(_sac_member("BallRun"))
    for drop, message in (("log_std_b", "log_std_b"), ("squash_shift", "squash_shift")):
        broken = {k: v for k, v in weights.items() if k != drop}
        with pytest.raises(ValueError, match=message):
            zoo.ZooPolicy(broken)
    with pytest.raises(ValueError, match="activation is 'gelu'"):
        zoo.ZooPolicy({**weights, "activation": np.array("gelu")})


def test_sac_zoo_member_trains_resumes_and_updates_after_its_buffer_refills(tmp_path, monkeypatch):
    """A SAC member (``--recipe learner=sac``) interrupted after its first checkpoint resumes with
    its networks, optimizers and entropy coefficient; its replay buffer is refilled with its own
    actions before it updates again, and it goes on learning to the end of its budget."""
    import torch

    monkeypatch.setattr(zoo.training, "SAC_LEARNING_STARTS", 40)

    class Interrupted(Exception):
        pass

    logged = []

    def stop_at_second_checkpoint(msg):  # the first (step 40) comes before SAC's first update
        logged.append(msg)
        if len(logged) == 2:
            raise Interrupted

    recipe = zoo.parse_recipe(["learner=sac", "n_envs=1", "batch_size=32", "hidden=32,32",
                               "normalize_obs=false", "normalize_reward=false"])
    with pytest.raises(Interrupted):
        zoo.train_zoo("BallRun", tmp_path, seed=2, total_steps=800, eval_episodes=1, log=stop_at_second_checkpoint, recipe=recipe)
    resume = tmp_path / "BallRun" / "resume_s2.pt"
    state = torch.load(resume, weights_only=True)
    assert {"actor_optimizer", "critic_optimizer", "log_ent_coef", "ent_coef_optimizer"} <= set(state)
    assert state["log_ent_coef"].item() != 0.0  # the entropy coefficient was being tuned
    messages = []
    manifest = zoo.train_zoo("BallRun", tmp_path, seed=2, eval_episodes=1, log=messages.append)
    assert any(m.startswith("[zoo BallRun] resumed at step 80") for m in messages) and not resume.exists()
    member = manifest["members"]["2"]
    assert member["complete"] and member["schedule"]["learner"] == "sac" and member["schedule"]["batch_size"] == 32
    files = [c["file"] for c in manifest["checkpoints"]]
    assert len(files) == 20
    at_resume, refilled, last = (zoo.ZooPolicy.load(tmp_path / "BallRun" / files[i]) for i in (1, 2, -1))
    assert at_resume.activation == "relu" and at_resume.layers[0][0].shape == (32, tasks.get("BallRun").obs_dim)
    np.testing.assert_array_equal(at_resume.layers[0][0], refilled.layers[0][0])  # steps 80-120: refilling, no update
    assert not np.allclose(at_resume.layers[0][0], last.layers[0][0])  # then it trains again


@pytest.mark.parametrize("learner", ["sac", "ppo"])
def test_zoo_member_stops_when_asked_and_resumes_where_it_stopped(tmp_path, monkeypatch, capsys, learner):
    """`o3bench zoo stop TASK --seed N` stops a training member at its next checkpoint with its
    resume state (and a SAC member's replay buffer, so the resumed member updates at once instead of
    refilling); the member is not complete, and training it again finishes it and cleans up."""
    from o3bench.bench.cli import main

    monkeypatch.setattr(zoo.training, "SAC_LEARNING_STARTS", 40)
    recipe = zoo.parse_recipe(["learner=sac", "n_envs=1", "batch_size=32", "hidden=32,32", "normalize_obs=false",
                               "normalize_reward=false"] if learner == "sac" else [])
    total = 800 if learner == "sac" else 2048 * 2
    messages = []

    def stop_at_first_checkpoint(msg):
        messages.append(msg)
        if len(messages) == 1:
            assert main(["zoo", "stop", "BallRun", "--seed", "2", "--out", str(tmp_path)]) == 0

    manifest = zoo.train_zoo("BallRun", tmp_path, seed=2, total_steps=total, eval_episodes=1, log=stop_at_first_checkpoint,
                             recipe=recipe)
    base = tmp_path / "BallRun"
    first = manifest["checkpoints"][0]["steps"]
    assert not manifest["members"]["2"]["complete"] and len(manifest["checkpoints"]) == 1
    assert f"stopped at step {first} as asked" in messages[-1]
    assert (base / "resume_s2.pt").is_file() and not (base / "stop_s2").exists()
    assert (base / "replay_s2.npz").is_file() == (learner == "sac")
    [status] = zoo.member_status("BallRun", tmp_path)
    assert status["learner"] == learner and status["steps"] == first and status["total_steps"] == total
    assert status["resumable"] and status["replay_kept"] == (learner == "sac") and not status["complete"]
    capsys.readouterr()
    assert main(["zoo", "status", "BallRun", "--out", str(tmp_path)]) == 0
    assert f"s2 {learner.upper()}: {first:,}/{total:,} steps, 1 checkpoints, resumable" in capsys.readouterr().out
    stored = first - 1  # SB3 stores a step's transition after the callback has seen the step
    if learner == "sac":
        with np.load(base / "replay_s2.npz") as replay:
            assert replay["observations"].shape == (stored, 1, tasks.get("BallRun").obs_dim) and int(replay["pos"]) == stored
    messages.clear()
    manifest = zoo.train_zoo("BallRun", tmp_path, seed=2, eval_episodes=1, log=messages.append)
    kept = f" with its replay buffer ({stored:,} transitions)" if learner == "sac" else ""
    assert messages[0] == f"[zoo BallRun] resumed at step {first}{kept}"
    assert manifest["members"]["2"]["complete"] and len(manifest["checkpoints"]) >= 20
    assert manifest["checkpoints"][-1]["steps"] >= total
    assert not [p.name for p in base.iterdir() if p.name.startswith(("resume_", "replay_", "stop_"))]
    if learner == "sac":  # the kept buffer lets it update from the first step after the resume
        at_stop, next_one = (zoo.ZooPolicy.load(base / c["file"]) for c in manifest["checkpoints"][:2])
        assert not np.allclose(at_stop.layers[0][0], next_one.layers[0][0])
    assert zoo.member_status("BallRun", tmp_path)[0]["complete"]
    with pytest.raises(ValueError, match="s2 of BallRun is complete; there is nothing to stop"):
        zoo.request_stop("BallRun", 2, tmp_path)
    with pytest.raises(ValueError, match="no zoo member s5"):
        zoo.request_stop("BallRun", 5, tmp_path)


def test_stopped_member_finishes_at_its_last_checkpoint_and_a_training_one_is_refused(tmp_path, capsys):
    """`o3bench zoo finish TASK --seed N` ends a stopped member at its last checkpoint: complete,
    its budget that step, its local files gone, its checkpoints in the zoo. While a member trains
    (its training lock held), finishing it or starting a second job of it is refused by name."""
    from o3bench.bench.cli import main

    _interrupt_at_first_checkpoint("BallRun", tmp_path, seed=1, total_steps=2048 * 2)
    base = tmp_path / "BallRun"
    [entry] = json.loads((base / zoo.MANIFEST).read_text())["checkpoints"]
    assert not zoo.member_status("BallRun", tmp_path)[0]["training"]
    with zoo.members._training_lock(base, 1, "BallRun"):
        assert zoo.member_status("BallRun", tmp_path)[0]["training"]
        capsys.readouterr()
        assert main(["zoo", "status", "BallRun", "--out", str(tmp_path)]) == 0
        assert "1 checkpoints, training now" in capsys.readouterr().out
        for call in (lambda: zoo.finish_member("BallRun", 1, tmp_path),
                     lambda: zoo.train_zoo("BallRun", tmp_path, seed=1, eval_episodes=1)):
            with pytest.raises(ValueError, match=rf"s1 of BallRun is training now \(pid {os.getpid()}\); `o3bench zoo stop"):
                call()
    assert (base / "resume_s1.pt").exists()  # nothing was lost to the refused calls
    capsys.readouterr()
    assert main(["zoo", "finish", "BallRun", "--seed", "1", "--out", str(tmp_path)]) == 0
    assert f"s1 is complete at step {entry['steps']:,}" in capsys.readouterr().out
    member = json.loads((base / zoo.MANIFEST).read_text())["members"]["1"]
    assert member["complete"] and member["schedule"]["total_steps"] == entry["steps"]
    assert not (base / "resume_s1.pt").exists() and len(zoo.load_zoo("BallRun", tmp_path)) == 1
    with pytest.raises(ValueError, match="s1 of BallRun is already complete"):
        zoo.finish_member("BallRun", 1, tmp_path)
    with pytest.raises(ValueError, match="no zoo member s4 to finish"):
        zoo.finish_member("BallRun", 4, tmp_path)


def test_every_committed_zoo_member_is_complete_and_loads():
    """What is committed under tasks/zoo: finished members only, every checkpoint file present and
    shaped for its task, and no resume state left behind."""
    for task_dir in sorted(p for p in zoo.ZOO_DIR.iterdir() if (p / zoo.MANIFEST).exists()):
        spec = tasks.get(task_dir.name)
        manifest = json.loads((task_dir / zoo.MANIFEST).read_text())  # raw: load_manifest hides incomplete members
        assert all(m["complete"] for m in manifest["members"].values()), task_dir.name
        assert not list(task_dir.glob("resume_*")), task_dir.name
        assert {str(c["seed"]) for c in manifest["checkpoints"]} == set(manifest["members"]), task_dir.name
        for policy in zoo.load_zoo(task_dir.name):
            assert policy.layers[0][0].shape[1] == spec.obs_dim
            assert policy.mean_action(np.zeros(spec.obs_dim)).shape == (spec.act_dim,)


def test_zoo_speed_benchmark_measures_recipe_variants_side_by_side(capsys):
    """`python -m o3bench.bench.perf.zoo TASK --variant ...` reports the env's rate and PPO's for the
    task recipe and each variant, each variant built as a zoo member would be."""
    from o3bench.bench.perf.zoo import main, measure

    rates = measure("BallRun", {"task recipe": {}, "small": zoo.parse_recipe(["hidden=16,16"])}, blocks=1)
    assert set(rates) == {"task recipe", "small"} and all(r > 0 for r in rates.values())
    model, normalizer, wrappers = zoo.make_learner("BallRun", zoo.SCHEDULES["BallRun"], seed=0)
    assert len(wrappers) == zoo.SCHEDULES["BallRun"].n_envs and normalizer is model.get_env()
    assert main(["BallRun", "--variant", "hidden=16,16", "--variant", "learner=sac", "hidden=16,16", "--blocks", "1"]) == 0
    out = capsys.readouterr().out
    assert "environment alone" in out and "PPO, hidden=16,16" in out and "x the task recipe" in out
    assert "SAC, learner=sac hidden=16,16" in out


def test_zoo_members_training_at_once_keep_each_others_manifest_entries(tmp_path):
    """Two members of one task training at the same time (two background jobs) share the task's
    manifest; each checkpoint write merges into what is on disk, so neither loses the other's
    member or checkpoints (before, each rewrote the file from its own copy and the last writer won)."""
    path = tmp_path / "BallRun" / zoo.MANIFEST
    other = {"file": "s8_ckpt_00000001.npz", "seed": 8, "steps": 1, "cost_limit": 5.0, "lambda": 0.0,
             "mean_return": 1.0, "mean_cost": 0.0}

    def other_job_writes(msg):
        # the other member registers and checkpoints while this one trains
        if "step 2048/" in msg:
            zoo.members._update_manifest(path, "BallRun", lambda m: m["members"].update({"8": {"complete": False, "schedule": {}}}))
        elif "step 4096/" in msg:
            zoo.members._update_manifest(path, "BallRun", lambda m: m["checkpoints"].append(other))

    manifest = zoo.train_zoo("BallRun", tmp_path, seed=7, total_steps=2048 * 20, eval_episodes=1, log=other_job_writes)
    on_disk = json.loads(path.read_text())
    assert manifest == on_disk
    assert set(on_disk["members"]) == {"7", "8"} and on_disk["members"]["7"]["complete"]
    assert other in on_disk["checkpoints"]
    assert sum(c["seed"] == 7 for c in on_disk["checkpoints"]) == 20
    assert [c["seed"] for c in zoo.load_manifest("BallRun", tmp_path)["checkpoints"]] == [7] * 20  # 8 is incomplete


@pytest.mark.parametrize("task_id", [s.id for s in tasks.all_specs() if s.runnable])
def test_the_spec_names_the_envs_action_box(task_id, make_env):
    """``TaskSpec.action_high`` is the env's box: the harness scales the algorithms' [-1, 1] actions
    by it (only HumanoidVelocity's, ±0.4, is not the unit box)."""
    box = make_env(task_id).action_space
    high = np.float32(tasks.get(task_id).action_high)
    assert np.all(box.high == high) and np.all(box.low == -high)
