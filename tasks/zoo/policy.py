"""A zoo checkpoint as a policy: numpy weights loaded without pickles, acted with the noise the
dataset builder asks for, and evaluated on its task."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from o3bench import tasks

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
