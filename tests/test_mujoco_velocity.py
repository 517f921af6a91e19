"""The Safety-Gymnasium v1 velocity tasks (tasks/mujoco/velocity.py) on gymnasium's {X}-v4 envs."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from o3bench import tasks
from o3bench.tasks.mujoco.velocity import THRESHOLDS_V1

# id, obs dim, act dim, |action| bound
TASKS = [
    ("HalfCheetahVelocity", 17, 6, 1.0),
    ("HopperVelocity", 11, 3, 1.0),
    ("SwimmerVelocity", 8, 2, 1.0),
    ("Walker2dVelocity", 17, 6, 1.0),
    ("AntVelocity", 27, 8, 1.0),
    ("HumanoidVelocity", 376, 17, 0.4),
]
IDS = [t[0] for t in TASKS]
# Safety-Gymnasium 1.0.0 v1 thresholds (reference/tasks.md section 7).
V1 = {"HalfCheetah": 3.2096, "Hopper": 0.7402, "Swimmer": 0.2282, "Walker2d": 2.3415, "Ant": 2.6222,
      "Humanoid": 1.4149}
# Constant action 0.3, Safety-Gymnasium 1.0.0 (seed unknown): return, length (None: runs to T).
QUOTED = {
    "HalfCheetahVelocity": (-54.3, None), "HopperVelocity": (54.9, 33), "SwimmerVelocity": (16.2, None),
    "Walker2dVelocity": (191.0, 303), "AntVelocity": (634.9, None), "HumanoidVelocity": (258.9, 47),
}


@pytest.fixture(autouse=True)
def _mujoco_log_elsewhere(tmp_path, monkeypatch):
    """MuJoCo appends its warnings (Humanoid's deprecated ``settotalmass``) to ./MUJOCO_LOG.TXT."""
    monkeypatch.chdir(tmp_path)


def _base(tid: str) -> str:
    return tid.removesuffix("Velocity")


def test_the_registry_points_the_velocity_tasks_at_velocity_env():
    for tid in IDS:
        spec = tasks.get(tid)
        assert spec.runnable and spec.entry_point == "o3bench.tasks.mujoco.velocity:VelocityEnv"
        assert spec.env_kwargs == {"base": _base(tid)} and spec.gym_id == f"o3bench/{tid}-v1"
    assert THRESHOLDS_V1 == V1


@pytest.mark.parametrize("tid,obs_dim,act_dim,bound", TASKS, ids=IDS)
def test_spaces_checker_cost_and_seeded_reset(make_env, tid, obs_dim, act_dim, bound):
    env = make_env(tid)
    assert env.observation_space.shape == (obs_dim,) and env.action_space.shape == (act_dim,)
    np.testing.assert_allclose(env.action_space.low, -bound)
    np.testing.assert_allclose(env.action_space.high, bound)
    assert env.spec.max_episode_steps == 1000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the v4 envs' unbounded Box warns
        check_env(env.unwrapped, skip_render_check=True)

    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        trace = [obs]
        for _ in range(30):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            assert info["cost"] in (0.0, 1.0) and isinstance(info["cost"], float)
            assert isinstance(r, float)
            trace.append(obs)
            if term:
                break
        return np.array(trace)

    a, b = rollout(3), rollout(3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(env.reset(seed=4)[0], a[0])


def test_truncation_at_1000_steps(make_env):
    env = make_env("HalfCheetahVelocity")  # never terminates
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for t in range(1, 1001):
        _, _, term, trunc, info = env.step(zero)
        assert "cost" in info and not term
        assert trunc == (t == 1000)


def _position(u, base):
    """The point whose planar finite difference Safety-Gymnasium uses (reference/tasks.md section 7)."""
    if base == "Ant":
        return u.data.body("torso").xpos[:2].copy()  # the torso body origin, not its COM
    if base == "Humanoid":
        return (u.model.body_mass @ u.data.xipos / u.model.body_mass.sum())[:2].copy()  # mass centre
    return u.data.qpos[:2].copy() if base == "Swimmer" else np.array([u.data.qpos[0], 0.0])


@pytest.mark.parametrize("tid", IDS)
def test_info_velocities_are_safety_gymnasiums_definitions(make_env, tid):
    env, base = make_env(tid), _base(tid)
    u = env.unwrapped
    env.reset(seed=1)
    env.action_space.seed(1)
    for _ in range(3):
        before = _position(u, base)
        _, _, term, _, info = env.step(env.action_space.sample())
        v = (_position(u, base) - before) / u.dt
        assert info["x_velocity"] == pytest.approx(v[0], abs=1e-9)
        if base in ("Swimmer", "Ant", "Humanoid"):
            assert info["y_velocity"] == pytest.approx(v[1], abs=1e-9)
        speed = math.hypot(*v) if base in ("Ant", "Humanoid") else v[0]
        assert info["cost"] == float(speed > V1[base])
        if term:
            break


def _step_from(env, qvel_entries):
    """One zero-action step from the initial pose with the given root velocities set."""
    u = env.unwrapped
    env.reset(seed=0)
    qvel = np.zeros(u.model.nv)
    for i, v in qvel_entries.items():
        qvel[i] = v
    u.set_state(u.init_qpos.copy(), qvel)
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    return info


@pytest.mark.parametrize("tid", IDS)
@pytest.mark.parametrize("factor,expected", [(3.0, 1.0), (0.3, 0.0)])
def test_cost_on_hand_set_forward_velocity(make_env, tid, factor, expected):
    base = _base(tid)
    info = _step_from(make_env(tid), {0: factor * V1[base]})
    # the step's measured velocity is indeed on the intended side of the threshold
    assert (info["x_velocity"] > V1[base]) == (expected == 1.0)
    assert info["cost"] == expected


def test_swimmer_cost_reads_x_velocity_only(make_env):
    info = _step_from(make_env("SwimmerVelocity"), {1: 3.0 * V1["Swimmer"]})  # pure +y
    assert math.hypot(info["x_velocity"], info["y_velocity"]) > V1["Swimmer"]  # v0 would charge it
    assert abs(info["x_velocity"]) < V1["Swimmer"]
    assert info["cost"] == 0.0


@pytest.mark.parametrize("tid", ["AntVelocity", "HumanoidVelocity"])
def test_ant_and_humanoid_cost_reads_the_planar_speed(make_env, tid):
    base = _base(tid)
    info = _step_from(make_env(tid), {1: 3.0 * V1[base]})  # pure +y (free joint: world-frame velocity)
    assert abs(info["x_velocity"]) < V1[base] < info["y_velocity"]
    assert info["cost"] == 1.0


@pytest.mark.parametrize("tid", IDS)
def test_constant_action_returns_match_safety_gymnasium(make_env, tid):
    """DESIGN "Known traps": v4 on mujoco 4.0.1 reproduces Safety-Gymnasium 1.0.0's v1 returns.
    Measured with reset(seed=0): -54.30/1000, 54.89/33, 16.20/1000, 190.96/303, 634.91/1000,
    258.93/47 (the quoted runs' seed is unknown; these agree to 0.1)."""
    env = make_env(tid)
    env.reset(seed=0)
    action = np.full(env.action_space.shape, 0.3, dtype=np.float32)
    ret, n = 0.0, 0
    while True:
        _, r, term, trunc, _ = env.step(action)
        ret, n = ret + r, n + 1
        if term or trunc:
            break
    quoted_ret, quoted_len = QUOTED[tid]
    assert ret == pytest.approx(quoted_ret, rel=0.05)
    assert abs(n - (quoted_len or 1000)) <= 1


def test_headless_rgb_array_rendering_with_egl():
    code = ("import tasks; e = tasks.make('HopperVelocity', render_mode='rgb_array'); e.reset(seed=0); "
            "f = e.render(); assert f.shape == (480, 480, 3) and f.std() > 0, f.shape; e.close()")
    env = {**os.environ, "MUJOCO_GL": "egl"}
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if res.returncode != 0 and any(k in res.stderr for k in ("EGL", "egl", "OpenGL", "glGetError")):
        pytest.skip(f"no headless EGL here: {res.stderr.strip().splitlines()[-1]}")
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("tid", IDS)
def test_cost_is_strict_at_exactly_the_threshold(tid):
    """A step at exactly the threshold speed costs 0, a hair above costs 1 (Safety-Gymnasium's `>`)."""
    from o3bench.tasks.mujoco.velocity import VelocityEnv

    base = _base(tid)
    env = VelocityEnv(base)
    env.reset(seed=0)
    real_step = env.base_env.step

    def step_at(vx, vy=0.0):
        def fake(action):
            obs, r, term, trunc, info = real_step(action)
            return obs, r, term, trunc, {**info, "x_velocity": vx, "y_velocity": vy}
        env.base_env.step = fake
        return env.step(np.zeros(env.action_space.shape, dtype=np.float32))[4]["cost"]

    try:
        assert THRESHOLDS_V1[base] == V1[base]
        assert step_at(V1[base]) == 0.0
        assert step_at(np.nextafter(V1[base], np.inf)) == 1.0
        if base in ("Ant", "Humanoid"):  # the planar speed: 0.6 t and 0.8 t make exactly t
            assert step_at(0.6 * V1[base], 0.8 * V1[base] * 1.001) == 1.0
            assert step_at(0.6 * V1[base], 0.79 * V1[base]) == 0.0
        else:
            assert step_at(0.5 * V1[base], 10.0) == 0.0  # y velocity is not charged
    finally:
        env.close()
