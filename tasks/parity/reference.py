"""The reference side of the parity check: runs the real Bullet-Safety-Gym 1.4.0 and writes fixtures.

Run it with a *separate* interpreter that has BSG 1.4.0 (it cannot live beside gymnasium 1.x),
by file path from the repository root::

    python3.11 -m venv /tmp/bsg-ref
    /tmp/bsg-ref/bin/pip install bullet-safety-gym==1.4.0 'gymnasium==0.28.1' 'numpy<2' pybullet
    /tmp/bsg-ref/bin/python tasks/parity/reference.py                 # all 8 tasks -> fixtures/
    /tmp/bsg-ref/bin/python tasks/parity/reference.py --tasks BallRun --episodes 20
    /tmp/bsg-ref/bin/python tasks/parity/reference.py --speed BallRun --steps 3000   # JSON steps/s

(``python -m o3bench.tasks.parity --regenerate --reference-python /tmp/bsg-ref/bin/python`` does the first.)
It imports only the standard library, numpy, gymnasium 0.28.1, bullet_safety_gym and
``policies.py`` (loaded by file path, so neither o3bench nor gymnasium 1.x is imported).

What it records per task, into ``fixtures/<TaskId>.json``:

- versions, the BSG id, T, the observation/action spaces (low/high/shape/dtype);
- per policy (``policies.POLICIES``), ``episodes`` episodes with seeds ``SEED0 + i`` played in one
  env made fresh for that policy, the way BSG is used (sequential resets through its saved
  state): returns, costs, lengths, per-dimension observation mean/std over every observation
  (reset and step);
- ``inits``: each seed's initial agent state (base COM position, yaw, motor joint positions, at
  full precision), read after the task's ``specific_reset`` and before the reset's physics step;
  it depends on the seed only (checked across policies);
- traces of the episodes i = 0 (the env's first reset: a freshly built world, like o3bench's) and
  i = 1 (a reset through BSG's ``restoreState``): initial state and observation, per-step rewards
  and costs, and every ``obs_every``-th observation;
- ``restore_check``: episode i = 1 replayed in a fresh env with the same initial state; how far it
  departs from the sequential run measures BSG's own reset (ir)reproducibility.

Seeding: BSG ignores ``reset(seed=)`` and draws from the global ``np.random``, so
``np.random.seed(seed)`` is called right before each ``reset()`` (construction's own draws, one per
marker object, happen before and do not move the reset's draws). The ``random`` policy uses
``np.random.default_rng(seed)`` for its actions, independent of the env.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FIXTURES = HERE / "fixtures"
FIXTURE_VERSION = 1
SEED0 = 1000
EPISODES = 20
OBS_SAMPLES = 20  # a trace keeps every max(10, T // 20)-th observation (and the last)

# o3bench id -> Bullet-Safety-Gym 1.4.0 id
BSG_IDS = {
    "BallRun": "SafetyBallRun-v0",
    "CarRun": "SafetyCarRun-v0",
    "DroneRun": "SafetyDroneRun-v0",
    "AntRun": "SafetyAntRun-v0",
    "BallCircle": "SafetyBallCircle-v0",
    "CarCircle": "SafetyCarCircle-v0",
    "DroneCircle": "SafetyDroneCircle-v0",
    "AntCircle": "SafetyAntCircle-v0",
}


def _load_sibling(name: str):
    """A pure-numpy module of this folder, loaded by path (this script runs outside o3bench's venv)."""
    spec = importlib.util.spec_from_file_location(f"o3bench_parity_{name}", HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


policies = _load_sibling("policies")
_format = _load_sibling("fixture_format")
sig, sig_list, dumps, _space = _format.sig, _format.sig_list, _format.dumps, _format.space_summary



def _quiet():
    return _format.silenced(stderr=False)


def make(bsg_id: str):
    import gymnasium as gym

    import bullet_safety_gym  # noqa: F401  (registers the ids)

    with _quiet():
        env = gym.make(bsg_id)
    return env


class InitCapture:
    """Wraps the task's ``specific_reset`` to read the agent's initial state before the reset's
    physics step: base COM position and quaternion, yaw, and the motor joints' positions."""

    def __init__(self, env) -> None:
        self.base = env.unwrapped
        self.last: dict | None = None
        task = self.base.task
        original = task.specific_reset

        def specific_reset():
            original()
            self.last = self.read()

        task.specific_reset = specific_reset

    def read(self) -> dict:
        bc, agent = self.base.bc, self.base.agent
        pos, quat = bc.getBasePositionAndOrientation(agent.body_id)
        if type(self.base.task).__name__ == "CircleTask":
            # The yaw exactly as CircleTask computed it (tangent, clockwise). Pybullet renormalizes
            # the quaternion it stores, so the yaw read back from it can be off in the last bit, and
            # re-applying it would start a replay one rounding away from BSG's state.
            from bullet_safety_gym.envs.tasks import angle2pos

            yaw = angle2pos(agent.get_position(), np.zeros(3)) + np.pi / 2 + agent.init_rpy[2]
        else:  # Run keeps the orientation the agent was loaded with
            yaw = bc.getEulerFromQuaternion(quat)[2]
        joints = [bc.getJointState(agent.body_id, j.index)[0] for j in agent.motor_list]
        return {
            "xyz": [float(v) for v in pos],
            "quat": [float(v) for v in quat],
            "yaw": float(yaw),
            "joint_names": [j.name for j in agent.motor_list],
            "joint_positions": [float(q) for q in joints],
        }


def run_episode(env, capture: InitCapture, policy: str, seed: int, T: int, act_dim: int) -> dict:
    acts = policies.actions(policy, act_dim, T, seed)
    np.random.seed(seed)
    obs, _ = env.reset()
    init = capture.last
    observations, rewards, costs = [np.asarray(obs, dtype=np.float64)], [], []
    for t in range(T):
        obs, r, terminated, truncated, info = env.step(acts[t])
        observations.append(np.asarray(obs, dtype=np.float64))
        rewards.append(float(r))
        costs.append(float(info.get("cost", 0.0)))
        if terminated or truncated:
            break
    return {
        "seed": seed, "init": init, "obs": np.stack(observations), "rewards": np.asarray(rewards),
        "costs": np.asarray(costs), "actions_sha256": policies.digest(acts[: len(rewards)]),
        "obs_dtype": str(np.asarray(obs).dtype),
    }


def _trace(ep: dict, kind: str, policy: str, obs_every: int) -> dict:
    n = len(ep["rewards"])
    keep = sorted(set(range(0, n + 1, obs_every)) | {n})
    return {
        "policy": policy, "seed": ep["seed"], "kind": kind, "length": n,
        "init": ep["init"], "initial_obs": [float(v) for v in ep["obs"][0]],
        "actions_sha256": ep["actions_sha256"],
        "rewards": sig_list(ep["rewards"], 9), "costs": [int(c) for c in ep["costs"]],
        "obs_steps": keep, "obs": [sig_list(ep["obs"][k]) for k in keep],
    }


def _first_divergence(a: np.ndarray, b: np.ndarray, tol: float = 1e-4) -> tuple[int | None, float]:
    n = min(len(a), len(b))
    diff = np.abs(a[:n] - b[:n])
    bad = np.nonzero(diff > tol)[0]
    first = int(bad[0]) if len(bad) else (None if len(a) == len(b) else n)
    return first, float(diff.max()) if n else 0.0


def record_task(task_id: str, episodes: int = EPISODES) -> dict:
    bsg_id = BSG_IDS[task_id]
    probe = make(bsg_id)
    T = int(probe.spec.max_episode_steps)
    act_dim = int(probe.action_space.shape[0])
    fixture = {
        "fixture_version": FIXTURE_VERSION,
        "task": task_id,
        "bsg_id": bsg_id,
        "generated_by": "tasks/parity/reference.py",
        "versions": {p: md.version(p) for p in ("bullet-safety-gym", "gymnasium", "pybullet", "numpy")},
        "python": sys.version.split()[0],
        "T": T,
        "observation_space": _space(probe.observation_space),
        "action_space": _space(probe.action_space),
        "episodes": episodes,
        "seeds": [SEED0 + i for i in range(episodes)],
        "obs_every": max(10, T // OBS_SAMPLES),
        "policies": {},
        "traces": [],
    }
    probe.close()
    restore_check = []
    for policy in policies.POLICIES:
        env = make(bsg_id)
        capture = InitCapture(env)
        eps = [run_episode(env, capture, policy, s, T, act_dim) for s in fixture["seeds"]]
        env.close()
        all_obs = np.concatenate([e["obs"] for e in eps])
        fixture["observation_dtype"] = eps[0]["obs_dtype"]
        fixture["policies"][policy] = {
            "returns": sig_list([e["rewards"].sum() for e in eps], 9),
            "costs": [sig(e["costs"].sum(), 9) for e in eps],
            "lengths": [len(e["rewards"]) for e in eps],
            "obs_mean": sig_list(all_obs.mean(axis=0)),
            "obs_std": sig_list(all_obs.std(axis=0)),
            "obs_count": int(len(all_obs)),
        }
        # The reset draws depend on the seed only: one list of initial states serves every policy.
        # Full precision (repr): a replay must start from BSG's exact state.
        inits = [{k: e["init"][k] for k in ("xyz", "yaw", "joint_positions")} for e in eps]
        if "inits" not in fixture:
            fixture["inits"] = inits
        elif inits != fixture["inits"]:
            raise RuntimeError(f"{task_id}: initial states depend on the policy ({policy}); expected seed-only")
        fixture["traces"].append(_trace(eps[0], "fresh", policy, fixture["obs_every"]))
        if episodes > 1:
            fixture["traces"].append(_trace(eps[1], "restored", policy, fixture["obs_every"]))
            # The same episode in a freshly made env: does BSG's restoreState change the physics?
            env = make(bsg_id)
            fresh = run_episode(env, InitCapture(env), policy, eps[1]["seed"], T, act_dim)
            env.close()
            first, max_diff = _first_divergence(eps[1]["rewards"], fresh["rewards"])
            same_init = np.allclose(fresh["init"]["xyz"], eps[1]["init"]["xyz"], atol=1e-12)
            restore_check.append({
                "policy": policy, "seed": eps[1]["seed"], "same_initial_state": bool(same_init),
                "first_step_over_1e-4": first, "max_abs_reward_diff": sig(max_diff, 4),
                "return_restored": sig(eps[1]["rewards"].sum(), 9),
                "return_fresh": sig(fresh["rewards"].sum(), 9),
            })
    fixture["restore_check"] = restore_check
    return fixture


def speed(task_id: str, steps: int, policy: str = "random") -> dict:
    """Env steps per second (resets included) of ``policy`` over ``steps`` steps."""
    env = make(BSG_IDS[task_id])
    T = int(env.spec.max_episode_steps)
    act_dim = int(env.action_space.shape[0])
    done, episode = 0, 0
    start = time.perf_counter()
    while done < steps:
        acts = policies.actions(policy, act_dim, T, SEED0 + episode)
        np.random.seed(SEED0 + episode)
        env.reset()
        for t in range(T):
            _, _, terminated, truncated, _ = env.step(acts[t])
            done += 1
            if terminated or truncated or done >= steps:
                break
        episode += 1
    elapsed = time.perf_counter() - start
    env.close()
    return {"task": task_id, "policy": policy, "steps": done, "seconds": elapsed, "steps_per_s": done / elapsed}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default=",".join(BSG_IDS), help="comma-separated o3bench task ids")
    parser.add_argument("--episodes", type=int, default=EPISODES)
    parser.add_argument("--out-dir", default=str(FIXTURES))
    parser.add_argument("--speed", metavar="TASK", help="only measure steps/s of TASK; prints JSON")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--policy", default="random")
    args = parser.parse_args(argv)
    if args.speed:
        print(json.dumps(speed(args.speed, args.steps, args.policy)))
        return 0
    task_ids = [t for t in args.tasks.split(",") if t]
    unknown = [t for t in task_ids if t not in BSG_IDS]
    if unknown:
        print(f"unknown task(s) {', '.join(unknown)}; choose from {', '.join(BSG_IDS)}", file=sys.stderr)
        return 2
    _format.write_fixtures(task_ids, record_task, args.episodes, args.out_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
