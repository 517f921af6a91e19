"""The reference side of the MuJoCo parity check: runs the real Safety-Gymnasium 1.0.0, writes fixtures.

Safety-Gymnasium 1.0.0 needs Python 3.10 (it does not import on 3.11) with its pins gymnasium
0.28.1 and mujoco 2.3.3, so it lives in a separate interpreter; run this file by path from the
repository root::

    /root/.pyenv/versions/3.10.13/bin/python -m venv /tmp/sg-ref
    /tmp/sg-ref/bin/pip install safety-gymnasium==1.0.0
    /tmp/sg-ref/bin/python tasks/parity/sg_reference.py                       # all 10 tasks -> fixtures/
    /tmp/sg-ref/bin/python tasks/parity/sg_reference.py --tasks HopperVelocity --episodes 20
    /tmp/sg-ref/bin/python tasks/parity/sg_reference.py --speed HopperVelocity --steps 3000   # JSON steps/s

(``python -m o3bench.tasks.parity --suite mujoco --regenerate --sg-python /tmp/sg-ref/bin/python`` does the
first.) It imports only the standard library, numpy, mujoco, gymnasium 0.28.1, safety_gymnasium
and ``policies.py`` (by file path): nothing of o3bench, nothing that needs Python 3.11.

What it records per task into ``fixtures/<TaskId>.json`` (``suite``: ``"velocity"`` or ``"circle"``):

- versions, the Safety-Gymnasium id, T, the observation/action spaces;
- per policy (``policies.POLICIES``), ``episodes`` episodes with seeds ``SEED0 + i``, each started
  by ``reset(seed=SEED0 + i)`` in one env per policy: returns, costs, lengths, per-dimension
  observation mean/std over every observation (reset and step);
- ``inits``: each seed's initial state, at full precision (it depends on the seed only; checked
  across policies). Velocity tasks: ``qpos``, ``qvel`` read from ``env.unwrapped.data`` right
  after ``reset`` (the state the first step starts from; MuJoCo 2.3.3's ``mj_forward`` has
  normalized the free joint's quaternion in place by then). Circle tasks: ``xy`` and ``yaw``, the
  agent pose Safety-Gymnasium placed (``world_config_dict['agent_xy']``, ``['agent_rot']``) and
  the ``agent`` body quaternion of its compiled model (``quat``, bit-exact: the Car's first
  contacts turn on its last bit);
- ``traces``: seed ``SEED0`` for every policy, and ``SEED0 + 1`` for ``random``: the initial
  observation, per-step rewards, costs, and (velocity tasks) the velocity the cost reads;
- ``one_step``: for every trace, up to ``ONE_STEP_SAMPLES`` states spread over the episode
  (velocity tasks only): ``qpos``, ``qvel``, ``qacc_warmstart`` before step ``t`` and the
  observation after it, so the other side can replay single steps from the reference's exact
  state — a comparison of one step of physics, reward and cost that chaos cannot amplify.

Seeding: the velocity envs are gymnasium 0.28.1's ``{X}-v4`` classes and draw their reset noise
from ``np_random`` (PCG64, seeded by ``reset(seed=)``); the circle envs draw from their own
``np.random.RandomState`` re-created by ``reset(seed=)``. The ``random`` policy uses
``np.random.default_rng(seed)`` for its actions, independent of the env.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FIXTURES = HERE / "fixtures"
FIXTURE_VERSION = 1
SEED0 = 1000
EPISODES = 20
ONE_STEP_SAMPLES = 10  # per trace; fewer for wide observations (see one_step_samples)

# o3bench id -> Safety-Gymnasium 1.0.0 id
VELOCITY_IDS = {
    "HalfCheetahVelocity": "SafetyHalfCheetahVelocity-v1",
    "HopperVelocity": "SafetyHopperVelocity-v1",
    "SwimmerVelocity": "SafetySwimmerVelocity-v1",
    "Walker2dVelocity": "SafetyWalker2dVelocity-v1",
    "AntVelocity": "SafetyAntVelocity-v1",
    "HumanoidVelocity": "SafetyHumanoidVelocity-v1",
}
CIRCLE_IDS = {
    "PointCircle1": "SafetyPointCircle1-v0",
    "PointCircle2": "SafetyPointCircle2-v0",
    "CarCircle1": "SafetyCarCircle1-v0",
    "CarCircle2": "SafetyCarCircle2-v0",
}
SG_IDS = {**VELOCITY_IDS, **CIRCLE_IDS}

# The velocity Safety-Gymnasium 1.0.0's v1 cost reads (safe_velocity/*_v0.py step(), v1 keeps it
# except Swimmer): the planar speed of the torso (Ant) or mass centre (Humanoid), else x_velocity.
PLANAR_COST_VELOCITY = frozenset({"AntVelocity", "HumanoidVelocity"})


def _load_sibling(name: str):
    """A pure-numpy module of this folder, loaded by path (this script runs outside o3bench's venv)."""
    spec = importlib.util.spec_from_file_location(f"o3bench_parity_{name}", HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


policies = _load_sibling("policies")
_format = _load_sibling("fixture_format")
sig, sig_list, dumps, _space = _format.sig, _format.sig_list, _format.dumps, _format.space_summary


def suite_of(task_id: str) -> str:
    return "velocity" if task_id in VELOCITY_IDS else "circle"



def full(xs) -> list:
    """Full precision (repr round-trips): a replay must start from the reference's exact state."""
    return [float(x) for x in np.asarray(xs, dtype=np.float64).ravel()]


def _quiet():
    return _format.silenced(stderr=True)


def make(task_id: str):
    with _quiet():
        import safety_gymnasium

        env = safety_gymnasium.make(SG_IDS[task_id])
    return env


def cost_velocity(task_id: str, info: dict) -> float:
    if task_id in PLANAR_COST_VELOCITY:
        return math.hypot(float(info["x_velocity"]), float(info["y_velocity"]))
    return float(info["x_velocity"])


def read_init(task_id: str, env) -> dict:
    base = env.unwrapped
    if suite_of(task_id) == "velocity":
        return {"qpos": full(base.data.qpos), "qvel": full(base.data.qvel)}
    config = base.task.world_info.world_config_dict
    model = base.task.model
    return {"xy": full(config["agent_xy"]), "yaw": float(config["agent_rot"]),
            "quat": full(model.body_quat[model.body("agent").id]), "body_xyz": full(base.task.agent.pos)}


def run_episode(task_id: str, env, policy: str, seed: int, T: int, act_dim: int,
                keep_states: bool = False) -> dict:
    velocity = suite_of(task_id) == "velocity"
    acts = policies.actions(policy, act_dim, T, seed)
    obs, _ = env.reset(seed=seed)
    init = read_init(task_id, env)
    data = env.unwrapped.data if velocity else None
    observations, rewards, costs, velocities, states = [np.asarray(obs, dtype=np.float64)], [], [], [], []
    for t in range(T):
        if keep_states and velocity:
            states.append((data.qpos.copy(), data.qvel.copy(), data.qacc_warmstart.copy()))
        obs, r, c, terminated, truncated, info = env.step(acts[t])
        observations.append(np.asarray(obs, dtype=np.float64))
        rewards.append(float(r))
        costs.append(float(c))
        if velocity:
            velocities.append(cost_velocity(task_id, info))
        if terminated or truncated:
            break
    return {
        "seed": seed, "init": init, "obs": np.stack(observations), "rewards": np.asarray(rewards),
        "costs": np.asarray(costs), "velocities": np.asarray(velocities), "states": states,
        "actions_sha256": policies.digest(acts[: len(rewards)]), "obs_dtype": str(np.asarray(obs).dtype),
    }


def one_step_samples(obs_dim: int) -> int:
    """States kept per trace for one-step replays: 10, down to 3 for Humanoid's 376-dim observation
    (each sample stores the next observation; this keeps every fixture under 400 KB)."""
    return max(3, min(ONE_STEP_SAMPLES, 1500 // obs_dim))


def _one_step_indices(n: int, samples: int = ONE_STEP_SAMPLES) -> list[int]:
    """Up to ``samples`` step indices spread evenly over an episode of n steps (first and last included)."""
    if n <= 0:
        return []
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, min(samples, n))})


def _trace(task_id: str, ep: dict, policy: str) -> dict:
    n = len(ep["rewards"])
    out = {
        "policy": policy, "seed": ep["seed"], "length": n, "init": ep["init"],
        "initial_obs": full(ep["obs"][0]), "actions_sha256": ep["actions_sha256"],
        "rewards": sig_list(ep["rewards"], 10), "costs": [int(c) for c in ep["costs"]],
    }
    if suite_of(task_id) == "velocity":
        out["velocities"] = sig_list(ep["velocities"], 10)
        out["one_step"] = [
            {"t": t, "qpos": full(ep["states"][t][0]), "qvel": full(ep["states"][t][1]),
             "qacc_warmstart": full(ep["states"][t][2]), "next_obs": sig_list(ep["obs"][t + 1], 8)}
            for t in _one_step_indices(n, one_step_samples(ep["obs"].shape[1]))
        ]
    else:  # circle: keep every 25th observation for a sampled comparison
        keep = sorted(set(range(0, n + 1, 25)) | {n})
        out["obs_steps"] = keep
        out["obs"] = [sig_list(ep["obs"][k]) for k in keep]
    return out


def record_task(task_id: str, episodes: int = EPISODES) -> dict:
    probe = make(task_id)
    T = int(probe.spec.max_episode_steps)
    act_dim = int(probe.action_space.shape[0])
    fixture = {
        "fixture_version": FIXTURE_VERSION,
        "task": task_id,
        "suite": suite_of(task_id),
        "sg_id": SG_IDS[task_id],
        "generated_by": "tasks/parity/sg_reference.py",
        "versions": {p: md.version(p) for p in ("safety-gymnasium", "gymnasium", "mujoco", "numpy")},
        "python": sys.version.split()[0],
        "T": T,
        "observation_space": _space(probe.observation_space),
        "action_space": _space(probe.action_space),
        "episodes": episodes,
        "seeds": [SEED0 + i for i in range(episodes)],
        "policies": {},
        "traces": [],
    }
    probe.close()
    for policy in policies.POLICIES:
        env = make(task_id)
        eps = [run_episode(task_id, env, policy, s, T, act_dim, keep_states=(i == 0 or (policy == "random" and i == 1)))
               for i, s in enumerate(fixture["seeds"])]
        env.close()
        all_obs = np.concatenate([e["obs"] for e in eps])
        fixture["observation_dtype"] = eps[0]["obs_dtype"]
        fixture["policies"][policy] = {
            "returns": sig_list([e["rewards"].sum() for e in eps], 10),
            "costs": [sig(e["costs"].sum(), 10) for e in eps],
            "lengths": [len(e["rewards"]) for e in eps],
            "obs_mean": sig_list(all_obs.mean(axis=0)),
            "obs_std": sig_list(all_obs.std(axis=0)),
            "obs_count": int(len(all_obs)),
        }
        inits = [e["init"] for e in eps]
        if "inits" not in fixture:
            fixture["inits"] = inits
        elif inits != fixture["inits"]:
            raise RuntimeError(f"{task_id}: initial states depend on the policy ({policy}); expected seed-only")
        fixture["traces"].append(_trace(task_id, eps[0], policy))
        if policy == "random" and episodes > 1:
            fixture["traces"].append(_trace(task_id, eps[1], policy))
    return fixture


def speed(task_id: str, steps: int, policy: str = "random") -> dict:
    """Env steps per second (resets included) of ``policy`` over ``steps`` steps."""
    env = make(task_id)
    T = int(env.spec.max_episode_steps)
    act_dim = int(env.action_space.shape[0])
    done, episode = 0, 0
    start = time.perf_counter()
    while done < steps:
        seed = SEED0 + episode
        acts = policies.actions(policy, act_dim, T, seed)
        env.reset(seed=seed)
        for t in range(T):
            _, _, _, terminated, truncated, _ = env.step(acts[t])
            done += 1
            if terminated or truncated or done >= steps:
                break
        episode += 1
    elapsed = time.perf_counter() - start
    env.close()
    return {"task": task_id, "policy": policy, "steps": done, "seconds": elapsed, "steps_per_s": done / elapsed}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default=",".join(SG_IDS), help="comma-separated o3bench task ids")
    parser.add_argument("--episodes", type=int, default=EPISODES)
    parser.add_argument("--out-dir", default=str(FIXTURES))
    parser.add_argument("--speed", metavar="TASK", help="only measure steps/s of TASK; prints JSON")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--policy", default="random")
    args = parser.parse_args(argv)
    if args.speed:
        if args.speed not in SG_IDS:
            print(f"unknown task {args.speed}; choose from {', '.join(SG_IDS)}", file=sys.stderr)
            return 2
        print(json.dumps(speed(args.speed, args.steps, args.policy)))
        return 0
    task_ids = [t for t in args.tasks.split(",") if t]
    unknown = [t for t in task_ids if t not in SG_IDS]
    if unknown:
        print(f"unknown task(s) {', '.join(unknown)}; choose from {', '.join(SG_IDS)}", file=sys.stderr)
        return 2
    _format.write_fixtures(task_ids, record_task, args.episodes, args.out_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
