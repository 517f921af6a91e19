"""Training one zoo member: SB3 PPO or SAC under the Lagrangian wrappers, its SB3 callback (PID
after every rollout, checkpoints on schedule, stop requests), resume and fork, and the export of
its actor to the numpy checkpoint format of :mod:`o3bench.tasks.zoo.policy`."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from o3bench import tasks
from o3bench.tasks.zoo.lagrangian import LagrangianCostWrapper, PIDLagrangian, ScaledActionWrapper
from o3bench.tasks.zoo.members import (MANIFEST, ZOO_DIR, _free_seed, _member_files, _read_manifest,
                                       _recorded_schedule, _training_lock, _update_manifest, _write_whole)
from o3bench.tasks.zoo.policy import ZooPolicy, evaluate_policy
from o3bench.tasks.zoo.schedule import SCHEDULES, ZooSchedule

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
