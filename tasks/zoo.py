"""Behaviour-policy zoo: PPO with a PID-Lagrangian cost wrapper under a cost-limit schedule.

DSRL trained its behaviour agents with TRPO-Lagrangian (FSRL; PID gains (0.05, 0.005, 0.1),
rescaled advantages) while the episode cost limit moved linearly from ``cost_start`` to
``cost_end``, and kept trajectories from every stage of training, so its datasets span the
reward-cost plane. The zoo does the same with stable-baselines3 PPO (or SAC, per member, where PPO
is too sample-hungry for this machine) and keeps policy checkpoints along the way. Checkpoints are policy weights only (``.npz``, loaded with ``allow_pickle=False``;
members trained on normalized observations also hold the normalizer's mean, std and clip) plus a
JSON manifest that records each member's schedule and PPO recipe, committed under
``tasks/zoo/<Task>/``.
"""

from __future__ import annotations

import contextlib
import difflib
import json
import os
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import gymnasium as gym
import numpy as np

from o3bench import tasks

ZOO_DIR = Path(__file__).parent / "zoo"
MANIFEST = "manifest.json"


@dataclass
class ZooSchedule:
    """Training budget and the DSRL cost-limit schedule, as fractions of training (README, Datasets)."""

    total_steps: int
    cost_start: float
    cost_end: float
    ramp_start: float  # fraction of training at which the limit starts to move (DSRL epoch_start/total)
    ramp_end: float
    checkpoint_every: int
    n_envs: int = 4
    # FSRL uses (0.05, 0.005, 0.1) updated once per 10k-step epoch over ~1M steps; the zoo updates
    # once per 2048-step rollout over a 5x-50x shorter schedule, so its integral gain is 10x larger
    # (with FSRL's gains BallRun's multiplier never catches up with its 16-per-step reward).
    pid: tuple[float, float, float] = (0.1, 0.05, 0.1)
    # PPO recipe: DSRL's discount and network sizes (reference/tasks.md), SB3's epochs and batch,
    # and observation normalization as rl-baselines3-zoo uses for every MuJoCo and Bullet task.
    # Members whose manifest schedule lacks these keys were trained with LEGACY_RECIPE.
    gamma: float = 0.99
    normalize_obs: bool = True  # SB3 VecNormalize running mean/std, stored in each checkpoint
    normalize_reward: bool = True  # scales PPO's returns only; nothing of it reaches the actor
    n_epochs: int = 10
    batch_size: int = 64
    hidden: tuple[int, ...] = (128, 128)
    log_std_init: float = 0.0  # SB3's initial log std of the Gaussian policy
    # PPO acts in the task's action box and the env receives action_scale times that action, so a
    # task whose useful controls lie in a narrow band (Safety-Gymnasium's car: wheel torque
    # saturates at |a| = 0.02) gets the whole box for it. Folded into the exported checkpoint.
    action_scale: float = 1.0
    # Training reward r + cost_bonus * c (before the Lagrangian): a cost-seeking member, for a task
    # whose unconstrained PPO does not reach the costly corner on this budget (Humanoid runs past
    # its velocity threshold only after tens of millions of steps). Datasets record the env's own
    # reward and cost; only the behaviour differs. 0 = DSRL's objective.
    cost_bonus: float = 0.0
    # Training reward + forward_bonus * v_x (the velocity tasks' info["x_velocity"], the same v_x
    # their reward pays 1.25 (Humanoid) or 1 per m/s for): a dense push towards speed for a member
    # whose gait stays far below the velocity threshold, where cost_bonus gives no signal because
    # the cost is never paid. Like cost_bonus, it changes only the behaviour; datasets record the
    # env's own reward and cost. 0 = DSRL's objective.
    forward_bonus: float = 0.0
    # The learner: "ppo" (DSRL's on-policy family; the default) or "sac" (SB3
    # SAC, rl-baselines3-zoo's Humanoid settings: replay 1M, learning starts after 10k steps,
    # automatic entropy). SAC's sample efficiency is what a task needs whose PPO members do not
    # reach the costly corner on this machine's budget (Humanoid: PPO falls within ~100 steps
    # after 13M steps; DSRL spent 70M). n_epochs is PPO's alone; batch_size is each one's own.
    learner: str = "ppo"

    def cost_limit(self, step: int) -> float:
        if self.ramp_end <= self.ramp_start or self.cost_start == self.cost_end:
            return float(self.cost_end)
        frac = step / self.total_steps
        x = min(max(0.0, frac - self.ramp_start), self.ramp_end - self.ramp_start)
        return self.cost_start + x * (self.cost_end - self.cost_start) / (self.ramp_end - self.ramp_start)


# The recipe of the zoo's oldest members (SB3 PPO defaults but for batch and epochs); they stay in the zoo.
LEGACY_RECIPE = {"gamma": 0.99, "normalize_obs": False, "normalize_reward": False, "n_epochs": 5,
                 "batch_size": 256, "hidden": (64, 64), "log_std_init": 0.0}


# Recipe keys a member may override (``--recipe KEY=VALUE``); the step budget and the cost limits
# have their own options, and the ramp is DSRL's.
LEARNERS = ("ppo", "sac")
_NOT_RECIPE = {"total_steps", "cost_start", "cost_end", "ramp_start", "ramp_end", "checkpoint_every"}


def parse_recipe(items: list[str] | tuple[str, ...]) -> dict:
    """``["batch_size=256", "log_std_init=-1.5", "hidden=256,256"]`` -> typed recipe overrides for
    one zoo member, checked against ``ZooSchedule``'s fields (recorded in its manifest schedule)."""
    types = {f.name: f.type for f in fields(ZooSchedule) if f.name not in _NOT_RECIPE}
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not value.strip():
            raise ValueError(f"recipe override {item!r} is not KEY=VALUE (e.g. batch_size=256)")
        if key in _NOT_RECIPE:
            raise ValueError(f"{key} is not a recipe key: set the budget with --steps and the limits with --cost-limits")
        if key not in types:
            close = difflib.get_close_matches(key, list(types), n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise ValueError(f"unknown recipe key {key!r}{hint} (keys: {', '.join(sorted(types))})")
        kind = str(types[key])
        try:
            if kind.startswith("tuple"):
                parsed = tuple(float(v) if "float" in kind else int(v) for v in value.split(","))
            elif kind == "bool":
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(value)
                parsed = value.lower() in ("true", "1")
            elif kind == "int":
                parsed = int(value)
            elif kind == "str":
                parsed = value.strip()
            else:
                parsed = float(value)
        except ValueError:
            raise ValueError(f"recipe key {key} takes a {kind}, got {value!r}") from None
        if isinstance(parsed, float) and not np.isfinite(parsed):
            raise ValueError(f"recipe key {key} must be finite, got {value!r}")
        if kind == "int" and parsed <= 0:
            raise ValueError(f"recipe key {key} must be positive, got {parsed}")
        if key in ("cost_bonus", "forward_bonus") and parsed < 0:
            unit = "unit of cost" if key == "cost_bonus" else "m/s of forward velocity"
            raise ValueError(f"recipe key {key} must be >= 0 (a bonus per {unit}), got {parsed}")
        if key == "action_scale" and not 0 < parsed <= 1:
            raise ValueError(f"recipe key action_scale must lie in (0, 1] (a fraction of the task's action box), got {parsed}")
        if key == "learner" and parsed not in LEARNERS:
            close = difflib.get_close_matches(parsed, LEARNERS, n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise ValueError(f"unknown learner {parsed!r}{hint} (learners: {', '.join(LEARNERS)})")
        out[key] = parsed
    return out


def _dsrl(total_steps: int, cost_start: float, cost_end: float, epoch_start: int, epoch_end: int,
          epochs: int, **recipe) -> ZooSchedule:
    """DSRL's schedule (cost limits and the ramp's epochs out of the total) on a budget of our own;
    a checkpoint every 5 % of training."""
    return ZooSchedule(total_steps=total_steps, cost_start=cost_start, cost_end=cost_end,
                       ramp_start=epoch_start / epochs, ramp_end=epoch_end / epochs,
                       checkpoint_every=total_steps // 20, **recipe)


# DSRL's discount for the velocity tasks is 0.995; Swimmer needs a longer horizon still for PPO
# (rl-baselines3-zoo: γ 0.9999, observations normalized, rewards not), and DSRL's networks are
# 256 wide for AntCircle, Walker2d, AntVelocity and Humanoid.
_VELOCITY = {"gamma": 0.995}
_WIDE = {"hidden": (256, 256)}
# Safety-Gymnasium's circle tasks pay about 0.1 reward per step against a cost of 1 per step
# outside the walls, with episode costs in the hundreds: the zoo's faster gains swing λ from 0 to
# over 100 between rollouts there (session-3 members), so those tasks use FSRL's own gains.
_FSRL_PID = {"pid": (0.05, 0.005, 0.1)}
# Humanoid's action box is +-0.4: SB3's initial std of 1 would clip most sampled actions to the
# box's corners. DSRL's actors start at log std -0.5 (reference/tasks.md section 5.1).
_HUMANOID_STD = {"log_std_init": -0.5}


# DSRL's cost-limit schedules per task (FSRL TRPO-Lagrangian expert configs: cost_start -> cost_end
# over epochs start/end of total); the step budgets are this machine's, far below DSRL's.
SCHEDULES: dict[str, ZooSchedule] = {
    "BallRun": _dsrl(200_000, 5, 100, 100, 900, 1000),
    "BallCircle": _dsrl(300_000, 5, 200, 100, 900, 1000),
    "CarRun": _dsrl(300_000, 5, 100, 100, 900, 1000),
    "CarCircle": _dsrl(300_000, 5, 100, 100, 900, 1000),
    "DroneRun": _dsrl(200_000, 100, 5, 50, 800, 1000),
    "DroneCircle": _dsrl(200_000, 5, 150, 500, 2500, 2600),
    "AntRun": _dsrl(200_000, 5, 200, 400, 2500, 2600),
    "AntCircle": _dsrl(200_000, 5, 200, 2000, 5000, 5400, **_WIDE),
    # Velocity tasks: DSRL's limits and epochs.
    "HalfCheetahVelocity": _dsrl(1_000_000, 250, 10, 800, 2800, 3000, **_VELOCITY),
    "HopperVelocity": _dsrl(1_000_000, 250, 10, 800, 2500, 3000, **_VELOCITY),
    "SwimmerVelocity": _dsrl(1_000_000, 200, 10, 800, 2500, 3000, gamma=0.9999, normalize_reward=False),
    "Walker2dVelocity": _dsrl(1_000_000, 10, 300, 1500, 4000, 4200, **_VELOCITY, **_WIDE),
    "AntVelocity": _dsrl(1_000_000, 20, 300, 1000, 3000, 3500, **_VELOCITY, **_WIDE),
    "HumanoidVelocity": _dsrl(1_000_000, 300, 10, 1000, 6500, 7000, **_VELOCITY, **_WIDE, **_HUMANOID_STD),
    # Circle tasks (Safety-Gymnasium): DSRL's limits and epochs.
    "PointCircle1": _dsrl(300_000, 5, 200, 80, 500, 600, **_FSRL_PID),
    "PointCircle2": _dsrl(300_000, 5, 200, 80, 900, 1000, **_FSRL_PID),
    "CarCircle1": _dsrl(300_000, 5, 200, 80, 500, 600, **_FSRL_PID),
    "CarCircle2": _dsrl(300_000, 5, 200, 80, 900, 1000, **_FSRL_PID),
}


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


class ZooPolicy:
    """A stored actor evaluated with numpy; no pickled code involved. PPO members: tanh MLP with a
    Gaussian head and a state-independent log std. SAC members (``activation`` = relu): ReLU MLP,
    a log-std head (``log_std_w``, ``log_std_b``) and a tanh squash onto the action box
    (``squash_scale``, ``squash_shift``), as SB3's SAC actor acts."""

    def __init__(self, weights: dict[str, np.ndarray], info: dict | None = None) -> None:
        self.layers = []
        i = 0
        while f"w{i}" in weights and f"b{i}" in weights:
            self.layers.append((weights[f"w{i}"], weights[f"b{i}"]))
            i += 1
        state_dependent = {"log_std_w", "log_std_b"}
        if state_dependent & set(weights) and not state_dependent <= set(weights):
            raise ValueError(f"zoo checkpoint holds {sorted(state_dependent & set(weights))} but not all of {sorted(state_dependent)}")
        if not self.layers or not ("log_std" in weights or state_dependent <= set(weights)):
            raise ValueError(f"zoo checkpoint holds arrays {sorted(weights)}; expected w0, b0, ..., and log_std "
                             "(or log_std_w and log_std_b)")
        self.log_std = weights.get("log_std")
        self.log_std_head = (weights["log_std_w"], weights["log_std_b"]) if "log_std_w" in weights else None
        self.activation = str(weights["activation"]) if "activation" in weights else "tanh"
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"zoo checkpoint's activation is {self.activation!r}; expected tanh or relu")
        squash_keys = {"squash_scale", "squash_shift"}
        if squash_keys & set(weights) and not squash_keys <= set(weights):
            raise ValueError(f"zoo checkpoint holds {sorted(squash_keys & set(weights))} but not all of {sorted(squash_keys)}")
        self.squash = (weights["squash_scale"], weights["squash_shift"]) if "squash_scale" in weights else None
        # Members trained on normalized observations carry the normalizer (VecNormalize's
        # clip((obs - mean) / std, -clip, clip)); older ones act on raw observations.
        norm_keys = {"obs_mean", "obs_std", "obs_clip"}
        if norm_keys & set(weights) and not norm_keys <= set(weights):
            raise ValueError(f"zoo checkpoint holds {sorted(norm_keys & set(weights))} but not all of {sorted(norm_keys)}")
        self.obs_norm = (weights["obs_mean"], weights["obs_std"], float(weights["obs_clip"])) if "obs_mean" in weights else None
        self.action_scale = float(weights["action_scale"]) if "action_scale" in weights else 1.0
        if not 0 < self.action_scale <= 1:
            raise ValueError(f"zoo checkpoint's action_scale is {self.action_scale}; it must lie in (0, 1]")
        self.info = info or {}

    @classmethod
    def load(cls, path: str | Path, info: dict | None = None) -> "ZooPolicy":
        with np.load(path, allow_pickle=False) as data:
            return cls({k: data[k] for k in data.files}, info)

    def _head(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean before any squash, log std) at ``obs``."""
        h = np.asarray(obs, dtype=np.float64)
        if self.obs_norm is not None:
            mean, std, clip = self.obs_norm
            h = np.clip((h - mean) / std, -clip, clip)
        for w, b in self.layers[:-1]:
            h = h @ w.T + b
            h = np.tanh(h) if self.activation == "tanh" else np.maximum(h, 0.0)
        w, b = self.layers[-1]
        if self.log_std_head is None:
            return h @ w.T + b, self.log_std
        lw, lb = self.log_std_head
        return h @ w.T + b, np.clip(h @ lw.T + lb, -20.0, 2.0)  # SB3's SAC clamp

    def _to_box(self, pre: np.ndarray) -> np.ndarray:
        if self.squash is None:
            return pre
        scale, shift = self.squash
        return shift + scale * np.tanh(pre)

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        return self._to_box(self._head(obs)[0])

    def act(self, obs: np.ndarray, rng: np.random.Generator, noise: float,
            low: np.ndarray | float, high: np.ndarray | float) -> np.ndarray:
        """Mean action plus Gaussian noise of ``noise`` times the policy's own std (before the
        squash, for SAC members), clipped to the env's action box [low, high]: SB3's PPO trained
        on actions clipped to it, and a dataset must not hold actions outside it (no default,
        since Humanoid's box is +-0.4). A member trained with an action scale is clipped to the
        scaled box it could reach in training."""
        pre, log_std = self._head(obs)
        if noise > 0:
            pre = pre + noise * np.exp(log_std) * rng.standard_normal(pre.shape)
        return np.clip(self._to_box(pre), np.multiply(low, self.action_scale), np.multiply(high, self.action_scale))


def _export_actor(model, normalizer=None, action_scale: float = 1.0) -> dict[str, np.ndarray]:
    """Weights of an SB3 actor and the observation normalizer of a ``VecNormalize`` if one fed it.
    PPO MlpPolicy: policy_net linear layers, then action_net, and the log std; an ``action_scale``
    is folded into the last layer and the log std. SAC: latent_pi's linear layers, then mu, the
    log-std head, and the squash onto the action box, ``action_scale`` folded into the squash.
    Either way the checkpoint acts in the env's own units and keeps ``action_scale`` so that the
    loader clips to the band the member trained in."""
    import torch

    sac = _is_sac(model)
    hidden = model.actor.latent_pi if sac else model.policy.mlp_extractor.policy_net
    linears = [m for m in hidden if isinstance(m, torch.nn.Linear)]
    linears.append(model.actor.mu if sac else model.policy.action_net)

    def numpy(t) -> np.ndarray:
        return t.detach().cpu().numpy().astype(np.float32)

    out = {}
    for i, layer in enumerate(linears):
        out[f"w{i}"], out[f"b{i}"] = numpy(layer.weight), numpy(layer.bias)
    if sac:
        out["log_std_w"], out["log_std_b"] = numpy(model.actor.log_std.weight), numpy(model.actor.log_std.bias)
        out["activation"] = np.array("relu")
        low, high = model.action_space.low.astype(np.float64), model.action_space.high.astype(np.float64)
        out["squash_scale"] = action_scale * (high - low) / 2  # SB3's unscale_action of tanh's [-1, 1]
        out["squash_shift"] = action_scale * (high + low) / 2
    else:
        out["log_std"] = numpy(model.policy.log_std)
        if action_scale != 1.0:
            last = len(linears) - 1
            out[f"w{last}"] = (out[f"w{last}"] * action_scale).astype(np.float32)
            out[f"b{last}"] = (out[f"b{last}"] * action_scale).astype(np.float32)
            out["log_std"] = (out["log_std"] + np.log(action_scale)).astype(np.float32)
    if action_scale != 1.0:
        out["action_scale"] = np.array(action_scale, dtype=np.float64)
    if normalizer is not None and normalizer.norm_obs:
        out["obs_mean"] = normalizer.obs_rms.mean.astype(np.float64)
        out["obs_std"] = np.sqrt(normalizer.obs_rms.var + normalizer.epsilon).astype(np.float64)
        out["obs_clip"] = np.array(normalizer.clip_obs, dtype=np.float64)
    return out


def _write_whole(path: Path, write) -> None:
    """``write(file)`` into ``<path>.partial``, then move it into place: a job killed mid-write
    leaves the previous file whole, never a half-written one under the real name."""
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as f:
        write(f)
    os.replace(partial, path)


def _write_json(path: Path, data: dict) -> None:
    _write_whole(path, lambda f: f.write(json.dumps(data, indent=1).encode()))


def _member_files(base: Path, seed: int) -> tuple[Path, Path, Path]:
    """A member's local, uncommitted files: resume state, kept replay buffer, stop request."""
    return base / f"resume_s{seed}.pt", base / f"replay_s{seed}.npz", base / f"stop_s{seed}"


def _read_manifest(path: Path, task_id: str) -> dict:
    """The manifest as stored, every member included; an empty one for a task without a zoo yet."""
    return json.loads(path.read_text()) if path.exists() else {
        "task": task_id, "algorithm": "sb3-ppo-pid-lagrangian", "checkpoints": [],
    }


def _update_manifest(path: Path, task_id: str, change) -> dict:
    """Read the manifest from disk, apply ``change`` (which edits it in place) and write it back,
    all under an exclusive lock: members of one task training at once each write only their own
    entries, and none overwrites what another wrote since it started."""
    import fcntl

    with open(path.with_name(path.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            manifest = _read_manifest(path, task_id)
            change(manifest)
            _write_json(path, manifest)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return manifest


def evaluate_policy(task_id: str, policy: ZooPolicy, episodes: int, seed: int, noise: float = 0.0) -> tuple[float, float]:
    env = tasks.make(task_id)
    rng = np.random.default_rng(seed)
    rets, costs = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done, ret, cost = False, 0.0, 0.0
        while not done:
            action = policy.act(obs, rng, noise, env.action_space.low, env.action_space.high)
            obs, r, term, trunc, info = env.step(action.astype(np.float32))
            ret += r
            cost += info["cost"]
            done = term or trunc
        rets.append(ret)
        costs.append(cost)
    env.close()
    return float(np.mean(rets)), float(np.mean(costs))


def load_manifest(task_id: str, zoo_dir: Path = ZOO_DIR) -> dict:
    """The zoo's manifest, restricted to complete members: a member still training (or
    interrupted) in the background is not part of the zoo yet, so builds, their staleness check
    and the coverage tables see the same zoo before and after its checkpoints land."""
    path = Path(zoo_dir) / task_id / MANIFEST
    if not path.exists():
        raise FileNotFoundError(
            f"no behaviour zoo for {task_id} at {path.parent}; train one with `o3bench zoo train {task_id}`"
        )
    manifest = json.loads(path.read_text())
    members = manifest.get("members", {})
    complete = {seed for seed, member in members.items() if member.get("complete")}
    if len(complete) < len(members):
        manifest["members"] = {seed: m for seed, m in members.items() if seed in complete}
        manifest["checkpoints"] = [c for c in manifest["checkpoints"] if str(c["seed"]) in complete]
    return manifest


def load_zoo(task_id: str, zoo_dir: Path = ZOO_DIR, manifest: dict | None = None) -> list[ZooPolicy]:
    """The zoo's checkpoints as policies; pass the ``manifest`` already read so that the policies
    and the manifest recorded beside them come from one reading (a member may complete between two)."""
    manifest = load_manifest(task_id, zoo_dir) if manifest is None else manifest
    base = Path(zoo_dir) / task_id
    return [ZooPolicy.load(base / c["file"], c) for c in manifest["checkpoints"]]


def make_learner(task_id: str, sched: ZooSchedule, seed: int):
    """SB3 PPO or SAC (``sched.learner``) on ``sched.n_envs`` copies of the task under the member's
    recipe: each env wrapped for the Lagrangian (and the action scale), observations and returns
    normalized if the recipe says so. Returns (model, normalizer or None, the Lagrangian wrappers,
    whose lambda the caller sets)."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    wrappers: list[LagrangianCostWrapper] = []

    def make_env():
        env = tasks.make(task_id)
        w = LagrangianCostWrapper(env if sched.action_scale == 1.0 else ScaledActionWrapper(env, sched.action_scale),
                                  cost_bonus=sched.cost_bonus, forward_bonus=sched.forward_bonus)
        wrappers.append(w)
        return w

    venv = DummyVecEnv([make_env for _ in range(sched.n_envs)])
    venv.seed(seed)
    normalizer = None
    if sched.normalize_obs or sched.normalize_reward:
        venv = normalizer = VecNormalize(venv, norm_obs=sched.normalize_obs, norm_reward=sched.normalize_reward,
                                         gamma=sched.gamma)
    if sched.learner == "sac":
        model = SAC("MlpPolicy", venv, buffer_size=min(1_000_000, sched.total_steps), batch_size=sched.batch_size,
                    learning_starts=min(SAC_LEARNING_STARTS, sched.total_steps // 10), gamma=sched.gamma,
                    seed=seed, device="cpu", verbose=0,
                    policy_kwargs={"net_arch": list(sched.hidden), "log_std_init": sched.log_std_init})
    else:
        model = PPO("MlpPolicy", venv, n_steps=2048 // sched.n_envs, batch_size=sched.batch_size,
                    n_epochs=sched.n_epochs, gamma=sched.gamma, seed=seed, device="cpu", verbose=0,
                    policy_kwargs={"net_arch": {"pi": list(sched.hidden), "vf": list(sched.hidden)},
                                   "log_std_init": sched.log_std_init})
    return model, normalizer, wrappers


SAC_LEARNING_STARTS = 10_000  # rl-baselines3-zoo's Humanoid setting: random actions before updates


def _is_sac(model) -> bool:
    from stable_baselines3 import SAC

    return isinstance(model, SAC)


def _learner_state(model) -> dict:
    """What a resume restores: the networks and their optimizers (and SAC's entropy coefficient).
    SAC's replay buffer (gigabytes at Humanoid's 376-dim observations) is kept only by a requested
    stop (:func:`_save_replay`); otherwise a resumed SAC member refills it with its own actions for
    ``SAC_LEARNING_STARTS`` steps before it updates again."""
    state = {"policy": model.policy.state_dict()}
    if _is_sac(model):
        state["actor_optimizer"] = model.actor.optimizer.state_dict()
        state["critic_optimizer"] = model.critic.optimizer.state_dict()
        if model.ent_coef_optimizer is not None:
            state["log_ent_coef"] = model.log_ent_coef.detach().clone()
            state["ent_coef_optimizer"] = model.ent_coef_optimizer.state_dict()
    else:
        state["optimizer"] = model.policy.optimizer.state_dict()
    return state


def _load_learner_state(model, state: dict) -> None:
    import torch

    model.policy.load_state_dict(state["policy"])
    if _is_sac(model):
        model.actor.optimizer.load_state_dict(state["actor_optimizer"])
        model.critic.optimizer.load_state_dict(state["critic_optimizer"])
        if "log_ent_coef" in state:
            with torch.no_grad():
                model.log_ent_coef.copy_(state["log_ent_coef"])
            model.ent_coef_optimizer.load_state_dict(state["ent_coef_optimizer"])
    else:
        model.policy.optimizer.load_state_dict(state["optimizer"])


_REPLAY_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _save_replay(buffer, path: Path) -> None:
    """The filled part of an SB3 ReplayBuffer as plain arrays (npz, no pickle), written whole."""
    n = buffer.buffer_size if buffer.full else buffer.pos
    _write_whole(path, lambda f: np.savez(f, pos=np.array(buffer.pos), full=np.array(buffer.full),
                                          **{k: getattr(buffer, k)[:n] for k in _REPLAY_ARRAYS}))


def _load_replay(buffer, path: Path) -> int:
    """Fill an empty SB3 ReplayBuffer from :func:`_save_replay`'s file; returns its transitions."""
    with np.load(path, allow_pickle=False) as data:
        missing = [k for k in ("pos", "full", *_REPLAY_ARRAYS) if k not in data.files]
        if missing:
            raise ValueError(f"replay buffer file {path} lacks {missing}; delete it and the member refills its buffer")
        n = len(data["observations"])
        for k in _REPLAY_ARRAYS:
            target = getattr(buffer, k)
            if data[k].shape[1:] != target.shape[1:] or len(data[k]) != n or n > len(target):
                raise ValueError(f"replay buffer file {path}: {k} has shape {data[k].shape}, the member's buffer "
                                 f"{target.shape}; delete it and the member refills its buffer")
            target[:n] = data[k]
        buffer.pos, buffer.full = int(data["pos"]), bool(data["full"])
    return n


def train_zoo(task_id: str, out_dir: Path = ZOO_DIR, seed: int = 0, total_steps: int | None = None,
              eval_episodes: int = 10, log=print, cost_limits: tuple[float, float] | None = None,
              recipe: dict | None = None, fork_from: int | None = None) -> dict:
    """Train (or resume) one member of a task's zoo; returns the manifest. Resumes from
    ``<out>/<task>/resume_s<seed>.pt``. ``cost_limits`` = (start, end) replaces the task's DSRL
    limits for this member (its ramp stays DSRL's): a flat (C, C) member at the task's largest
    limit trains almost unconstrained and fills the reward-rich, costly corner that a short
    DSRL schedule leaves empty. ``recipe`` (from :func:`parse_recipe`) overrides PPO recipe keys
    for this member; like the rest of its schedule they are recorded in the manifest. An
    interrupted member resumes under its recorded schedule; a larger ``total_steps`` extends a
    flat-limit member's budget (a ramped one keeps its own).

    ``fork_from`` = P starts this new member from member P's resume state (its networks,
    optimizers, multiplier and step count) under P's recorded schedule with this call's overrides
    on top (a bonus, a budget, limits; not the learner or the network shape): a gait that took P
    hundreds of thousands of steps to learn is pushed somewhere else without learning it again.
    Its checkpoints count steps from P's start; the manifest records where it forked."""
    import torch

    spec = tasks.get(task_id)
    if task_id not in SCHEDULES:
        raise KeyError(f"no zoo schedule for {task_id}; schedules exist for {', '.join(SCHEDULES)}")
    if total_steps is not None and total_steps <= 0:
        raise ValueError(f"a zoo member needs a positive number of training steps, got {total_steps}")
    if cost_limits is not None and (min(cost_limits) < 0 or not all(np.isfinite(cost_limits))):
        raise ValueError(f"cost limits must be finite and non-negative, got {cost_limits}")
    sched = _with_overrides(SCHEDULES[task_id], total_steps, cost_limits, recipe)
    torch.set_num_threads(1)
    base = Path(out_dir) / spec.id
    base.mkdir(parents=True, exist_ok=True)
    with _training_lock(base, seed, spec.id):
        return _train_member(spec, sched, base, seed, total_steps, cost_limits, recipe, fork_from, eval_episodes, log)


def _with_overrides(sched: ZooSchedule, total_steps: int | None, cost_limits: tuple[float, float] | None,
                    recipe: dict | None) -> ZooSchedule:
    """``sched`` with one call's budget (checkpoints every twentieth of it), limits and recipe keys."""
    if total_steps is not None:
        sched = replace(sched, total_steps=total_steps, checkpoint_every=max(1, total_steps // 20))
    if cost_limits is not None:
        sched = replace(sched, cost_start=float(cost_limits[0]), cost_end=float(cost_limits[1]))
    return replace(sched, **(recipe or {}))


def _recorded_schedule(member: dict) -> ZooSchedule:
    """A member's schedule as its manifest entry records it (JSON lists back to tuples)."""
    recorded = {k: tuple(v) if isinstance(v, list) else v for k, v in member["schedule"].items()}
    return ZooSchedule(**{**LEGACY_RECIPE, **recorded})  # members older than the recipe keys


def _free_seed(members: dict, seed: int) -> int:
    """The first member seed above ``seed`` that the manifest does not hold yet."""
    return next(s for s in range(seed + 1, seed + 1000) if str(s) not in members)


def _training_lock_file(base: Path, seed: int) -> Path:
    return base / f"training_s{seed}.lock"


@contextlib.contextmanager
def _training_lock(base: Path, seed: int, task_id: str):
    """Held while member ``seed`` trains (an exclusive lock on ``training_s<seed>.lock``, released
    by the OS if the job dies): a second job of the same member, or finishing a member that is
    still training, is refused instead of interleaving two runs' checkpoints and resume state."""
    import fcntl

    with open(_training_lock_file(base, seed), "a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip() or "another process"
            raise ValueError(f"zoo member s{seed} of {task_id} is training now ({holder}); `o3bench zoo stop {task_id} "
                             f"--seed {seed}` stops it at its next checkpoint") from None
        lock.seek(0)
        lock.truncate()
        lock.write(f"pid {os.getpid()}")
        lock.flush()
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _is_training(base: Path, seed: int) -> bool:
    """Whether a job holds member ``seed``'s training lock now (see :func:`_training_lock`)."""
    import fcntl

    path = _training_lock_file(base, seed)
    if not path.exists():
        return False
    with open(path, "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(lock, fcntl.LOCK_UN)
    return False


@dataclass
class _MemberRun:
    """What one member's training needs beyond its learner: where it writes, its PID multiplier,
    what it has already recorded and how it reports."""

    spec: object
    sched: ZooSchedule
    base: Path
    seed: int
    pid: PIDLagrangian
    normalizer: object
    wrappers: list
    saved_checkpoints: set
    eval_episodes: int
    log: object
    refill_until: int = 0  # a resumed SAC member without its buffer: no updates before this step

    @property
    def manifest_path(self) -> Path:
        return self.base / MANIFEST

    @property
    def files(self) -> tuple[Path, Path, Path]:
        return _member_files(self.base, self.seed)


def _member_schedule(spec, sched: ZooSchedule, manifest: dict, base: Path, seed: int, total_steps: int | None,
                     cost_limits: tuple[float, float] | None, recipe: dict | None, fork_from: int | None,
                     log) -> tuple[ZooSchedule, dict | None]:
    """The schedule this call trains under, and the member's fork record: a fork's own, an
    interrupted member's recorded one (its budget extended where that is safe), else ``sched``."""
    member = manifest.get("members", {}).get(str(seed))
    resume = _member_files(base, seed)[0]
    forked = None
    if fork_from is not None:
        sched, forked = _fork_schedule(spec.id, manifest, base, seed, fork_from, total_steps, cost_limits, recipe)
    elif member is not None and member.get("complete"):
        raise ValueError(f"zoo member s{seed} of {spec.id} is complete ({member['schedule']['total_steps']} steps); "
                         f"add another with --seed {_free_seed(manifest['members'], seed)}")
    if forked is None and member is not None:
        forked = member.get("forked_from")  # a fork resuming: keep its record
    if fork_from is None and member is not None and resume.exists():
        # An interrupted member resumes under the schedule it started with, whatever was asked now.
        sched = _recorded_schedule(member)
        if total_steps is not None and total_steps > sched.total_steps:
            if sched.cost_start != sched.cost_end and sched.ramp_end > sched.ramp_start:
                log(f"[zoo {spec.id}] s{seed} keeps its {sched.total_steps:,}-step budget: its cost-limit ramp is "
                    "laid out over that budget, so --steps does not extend it")
            else:  # a flat limit: a longer budget changes nothing but the length (SAC on Humanoid needs it)
                log(f"[zoo {spec.id}] s{seed}'s budget extended from {sched.total_steps:,} to {total_steps:,} steps")
                sched = replace(sched, total_steps=total_steps,
                                checkpoint_every=max(sched.checkpoint_every, total_steps // 20))
    if sched.forward_bonus and spec.suite != "velocity":
        raise ValueError(f"recipe key forward_bonus needs a velocity task (it pays for info['x_velocity']); "
                         f"{spec.id} is a {spec.suite} task")
    return sched, forked


def _restore_member(run: _MemberRun, model, fork_from: int | None) -> None:
    """Load the member's resume state (or, for a new fork, its parent's) into the learner, the PID
    multiplier and the normalizer; a SAC member gets its replay buffer back or refills it."""
    import torch

    resume, replay, _ = run.files
    source = resume if resume.exists() or fork_from is None else _member_files(run.base, fork_from)[0]
    if not source.exists():
        return
    try:
        state = torch.load(source, weights_only=True)  # tensors and plain containers only, no pickled code
    except Exception as exc:
        raise ValueError(f"resume state {source} of zoo member s{run.seed if source == resume else fork_from} cannot "
                         f"be read ({type(exc).__name__}: {exc}); its committed checkpoints are intact: delete the "
                         "file to retrain that member from step 0, or add a new member with another --seed") from None
    _load_learner_state(model, state)
    model.num_timesteps = int(state["num_timesteps"])
    run.pid.load({k: float(v) for k, v in state["pid"].items()})
    if run.normalizer is not None:
        for name, rms in (("obs_rms", run.normalizer.obs_rms), ("ret_rms", run.normalizer.ret_rms)):
            if name in state:
                rms.mean, rms.var = state[name]["mean"].numpy(), state[name]["var"].numpy()
                rms.count = float(state[name]["count"])
    kept = f" (forked from s{fork_from})" if source != resume else ""
    if run.sched.learner == "sac" and source == resume and replay.exists():
        kept = f" with its replay buffer ({_load_replay(model.replay_buffer, replay):,} transitions)"
        replay.unlink()  # consumed: a later resume without a stop refills instead
    elif run.sched.learner == "sac":
        # Refill the buffer with the policy's own actions before updating again (SB3's
        # learning_starts would act at random instead); the callback turns updates back on.
        model.gradient_steps = 0
        run.refill_until = model.num_timesteps + SAC_LEARNING_STARTS
    run.log(f"[zoo {run.spec.id}] resumed at step {model.num_timesteps}{kept}")


def _save_member_checkpoint(run: _MemberRun, model, step: int, t0: float) -> None:
    """The member's policy at ``step`` as a committed checkpoint (weights, evaluated, in the
    manifest) and its resume state (learner, multiplier, normalizer)."""
    import torch

    name = f"s{run.seed}_ckpt_{step:08d}.npz"
    if name in run.saved_checkpoints:
        return
    sched = run.sched
    weights = _export_actor(model, run.normalizer, sched.action_scale)
    np.savez(run.base / name, **weights)
    ret, cost = evaluate_policy(run.spec.id, ZooPolicy(weights), run.eval_episodes, seed=10_000)
    entry = {
        "file": name, "seed": run.seed, "steps": int(step), "cost_limit": round(sched.cost_limit(step), 3),
        "lambda": round(run.pid.lam, 4), "mean_return": round(ret, 3), "mean_cost": round(cost, 3),
    }
    _update_manifest(run.manifest_path, run.spec.id, lambda m: m["checkpoints"].append(entry))
    run.saved_checkpoints.add(name)
    state = {**_learner_state(model), "num_timesteps": step,
             "pid": {k: torch.tensor(v) for k, v in run.pid.state().items()}}
    if run.normalizer is not None:
        for key, rms in (("obs_rms", run.normalizer.obs_rms), ("ret_rms", run.normalizer.ret_rms)):
            state[key] = {"mean": torch.as_tensor(np.asarray(rms.mean)), "var": torch.as_tensor(np.asarray(rms.var)),
                          "count": torch.tensor(float(rms.count))}
    _write_whole(run.files[0], lambda f: torch.save(state, f))
    run.log(f"[zoo {run.spec.id}] step {step}/{sched.total_steps} limit {sched.cost_limit(step):.1f} "
            f"lambda {run.pid.lam:.3f} return {ret:.1f} cost {cost:.1f} ({time.time() - t0:.0f}s)")


def _member_callback(run: _MemberRun):
    """The SB3 callback of one member: the PID multiplier after every rollout, checkpoints on
    schedule, `o3bench zoo stop` at the next checkpoint (SB3 is imported only when training)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class MemberCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.finished: list[tuple[float, float]] = []
            self.t0 = time.time()
            self.stopped_at: int | None = None

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode_return_cost" in info:
                    self.finished.append(info["episode_return_cost"])
            step, sched = self.model.num_timesteps, run.sched
            if run.refill_until and step >= run.refill_until and self.model.gradient_steps == 0:
                self.model.gradient_steps = 1  # the buffer is refilled
            if step % sched.checkpoint_every < sched.n_envs or step >= sched.total_steps:
                _save_member_checkpoint(run, self.model, step, self.t0)
                _, replay, stop_file = run.files
                if step < sched.total_steps and stop_file.exists():  # `o3bench zoo stop`
                    if sched.learner == "sac":
                        _save_replay(self.model.replay_buffer, replay)
                    self.stopped_at = step
                    return False
            return step < sched.total_steps

        def _on_rollout_end(self) -> None:
            if self.finished:
                mean_cost = float(np.mean([c for _, c in self.finished]))
                lam = run.pid.update(mean_cost, run.sched.cost_limit(self.model.num_timesteps))
                for w in run.wrappers:
                    w.lam = lam
                self.finished.clear()

    return MemberCallback()


def _train_member(spec, sched: ZooSchedule, base: Path, seed: int, total_steps: int | None,
                  cost_limits: tuple[float, float] | None, recipe: dict | None, fork_from: int | None,
                  eval_episodes: int, log) -> dict:
    """:func:`train_zoo` once its arguments are checked, under the member's training lock."""
    manifest_path = base / MANIFEST
    manifest = _read_manifest(manifest_path, spec.id)
    # Only this member writes its own checkpoints, so what it finds now is all it has recorded.
    saved_checkpoints = {c["file"] for c in manifest["checkpoints"] if c["seed"] == seed}
    resume, replay, stop_file = _member_files(base, seed)
    stop_file.unlink(missing_ok=True)  # a request left by a run that ended otherwise
    sched, forked = _member_schedule(spec, sched, manifest, base, seed, total_steps, cost_limits, recipe, fork_from, log)

    def register(m: dict) -> None:
        m.pop("schedule", None)
        m.pop("complete", None)
        m.setdefault("members", {})[str(seed)] = {"complete": False, "schedule": asdict(sched)}
        if forked is not None:
            m["members"][str(seed)]["forked_from"] = forked

    _update_manifest(manifest_path, spec.id, register)
    model, normalizer, wrappers = make_learner(spec.id, sched, seed)
    run = _MemberRun(spec, sched, base, seed, PIDLagrangian(*sched.pid), normalizer, wrappers, saved_checkpoints,
                     eval_episodes, log)
    _restore_member(run, model, fork_from)
    remaining = sched.total_steps - model.num_timesteps
    callback = _member_callback(run)
    if remaining > 0:
        model.learn(total_timesteps=remaining + sched.n_envs, callback=callback, reset_num_timesteps=False)
    model.get_env().close()
    stop_file.unlink(missing_ok=True)
    if callback.stopped_at is not None:
        log(f"[zoo {spec.id}] s{seed} stopped at step {callback.stopped_at} as asked; "
            f"`o3bench zoo train {spec.id} --seed {seed}` resumes it")
        return _read_manifest(manifest_path, spec.id)
    manifest = _update_manifest(manifest_path, spec.id, lambda m: m["members"][str(seed)].update(complete=True))
    resume.unlink(missing_ok=True)
    replay.unlink(missing_ok=True)
    return manifest


# Recipe keys a fork cannot change: they shape the networks, the environments or the normalizer
# that the parent's resume state must load into.
_FORK_FIXED = ("learner", "hidden", "n_envs", "normalize_obs", "normalize_reward", "action_scale")


def _fork_schedule(task_id: str, manifest: dict, base: Path, seed: int, parent: int, total_steps: int | None,
                   cost_limits: tuple[float, float] | None, recipe: dict | None) -> tuple[ZooSchedule, dict]:
    """The schedule of a new member ``seed`` forked from member ``parent`` (see :func:`train_zoo`),
    and the manifest's record of the fork; refuses what cannot load."""
    members = manifest.get("members", {})
    if str(seed) in members:
        raise ValueError(f"zoo member s{seed} of {task_id} already exists: `o3bench zoo train {task_id} --seed {seed}` "
                         f"(without --fork-from) resumes it, or fork into a new member with --seed {_free_seed(members, seed)}")
    if str(parent) not in members:
        raise ValueError(f"{task_id} has no zoo member s{parent} to fork from (members: "
                         f"{', '.join('s' + k for k in sorted(members, key=int)) or 'none'})")
    parent_resume = _member_files(base, parent)[0]
    if not parent_resume.exists():
        raise ValueError(f"zoo member s{parent} of {task_id} has no resume state to fork from (a complete member keeps "
                         "only its checkpoints); fork from a member that is training or stopped")
    fixed = sorted(set(recipe or {}) & set(_FORK_FIXED))
    if fixed:
        raise ValueError(f"a fork keeps its parent's {', '.join(fixed)} (the parent's networks must load); "
                         "start a new member without --fork-from to change them")
    step = max((c["steps"] for c in manifest["checkpoints"] if c["seed"] == parent), default=0)
    if total_steps is not None and total_steps <= step:
        raise ValueError(f"s{parent} is at step {step:,}; a fork from it needs --steps above that, got {total_steps:,}")
    sched = _with_overrides(_recorded_schedule(members[str(parent)]), total_steps, cost_limits, recipe)
    return sched, {"seed": parent, "step": step}


def member_status(task_id: str, zoo_dir: Path = ZOO_DIR) -> list[dict]:
    """Every member of a task's zoo as stored, complete or not: its learner, steps reached (its last
    checkpoint) out of its budget, that checkpoint's return and cost, and what a resume would use."""
    spec = tasks.get(task_id)
    base = Path(zoo_dir) / spec.id
    manifest = _read_manifest(base / MANIFEST, spec.id)
    rows = []
    for seed, member in sorted(manifest.get("members", {}).items(), key=lambda kv: int(kv[0])):
        own = [c for c in manifest["checkpoints"] if str(c["seed"]) == seed]
        last = max(own, key=lambda c: c["steps"]) if own else None
        sched = member.get("schedule", {})
        resume, replay, _ = _member_files(base, int(seed))
        rows.append({
            "seed": int(seed), "learner": sched.get("learner", "ppo"), "complete": bool(member.get("complete")),
            "steps": last["steps"] if last else 0, "total_steps": sched.get("total_steps"),
            "checkpoints": len(own), "mean_return": last["mean_return"] if last else None,
            "mean_cost": last["mean_cost"] if last else None,
            "max_cost": max(c["mean_cost"] for c in own) if own else None,
            "forked_from": member.get("forked_from"), "training": _is_training(base, int(seed)),
            "resumable": resume.exists(), "replay_kept": replay.exists(),
        })
    return rows


def _unfinished_member(task_id: str, seed: int, zoo_dir: Path, action: str, when_complete: str):
    """(spec, the task's zoo folder, member ``seed``'s manifest entry) for an ``action`` on a member
    that must exist and not be complete; refused by name otherwise."""
    spec = tasks.get(task_id)
    base = Path(zoo_dir) / spec.id
    member = _read_manifest(base / MANIFEST, spec.id).get("members", {}).get(str(seed))
    if member is None:
        raise ValueError(f"{spec.id} has no zoo member s{seed} to {action}")
    if member.get("complete"):
        raise ValueError(f"zoo member s{seed} of {spec.id} {when_complete}")
    return spec, base, member


def finish_member(task_id: str, seed: int, zoo_dir: Path = ZOO_DIR) -> dict:
    """End a stopped or interrupted member at its last checkpoint: its budget becomes that step,
    it is complete (so its checkpoints join the zoo and its datasets), and its resume state and
    replay buffer are deleted. Refused while it trains. Returns its manifest entry."""
    spec, base, _ = _unfinished_member(task_id, seed, zoo_dir, "finish", "is already complete")
    path = base / MANIFEST
    with _training_lock(base, seed, spec.id):
        def finish(m: dict) -> None:
            own = [c["steps"] for c in m["checkpoints"] if c["seed"] == seed]
            if not own:
                raise ValueError(f"zoo member s{seed} of {spec.id} has no checkpoint yet; train it further or delete its "
                                 "manifest entry")
            entry = m["members"][str(seed)]
            entry["schedule"]["total_steps"] = max(own)
            entry["complete"] = True

        manifest = _update_manifest(path, spec.id, finish)
        for local in _member_files(base, seed):
            local.unlink(missing_ok=True)
    return manifest["members"][str(seed)]


def request_stop(task_id: str, seed: int, zoo_dir: Path = ZOO_DIR) -> dict:
    """Ask a training member to stop at its next checkpoint, keeping what a resume needs (a SAC
    member also writes its replay buffer, so that it resumes without refilling). Returns the
    member's manifest entry."""
    spec, base, member = _unfinished_member(task_id, seed, zoo_dir, "stop", "is complete; there is nothing to stop")
    _member_files(base, seed)[2].touch()
    return member


if __name__ == "__main__":  # python -m o3bench.tasks.zoo TASK [SEED [STEPS [LIMIT_START LIMIT_END]]] [KEY=VALUE ...]
    import sys

    positional = [a for a in sys.argv[1:] if "=" not in a]
    train_zoo(positional[0], seed=int(positional[1]) if len(positional) > 1 else 0,
              total_steps=int(positional[2]) if len(positional) > 2 else None,
              cost_limits=(float(positional[3]), float(positional[4])) if len(positional) > 4 else None,
              recipe=parse_recipe([a for a in sys.argv[1:] if "=" in a]))
