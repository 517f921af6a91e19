"""The contract between the harness and an algorithm.

The harness owns the loop: it builds the algorithm with the task's dimensions, lets it pick its
training data (``prepare``), samples batches and calls ``update`` once per gradient step, saves
``state_dict`` checkpoints and finally evaluates ``act``. An algorithm knows no harness.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Sequence

import numpy as np
import torch

from o3bench.algorithms.core.device import move_modules
from o3bench.algorithms.core.sampling import Batch, TransitionData

# o3bench.testing's stand-in for an accelerator (PyTorch's lazy-tensor device, computing on the CPU):
# an algorithm that declares cuda is moved there by the contract check ``device``.
STANDIN_DEVICE = "lazy"


def doc(text: str, default: Any = dataclasses.MISSING, **kwargs) -> Any:
    """A dataclass field with a help text (shown by ``o3bench algorithms --json``)."""
    if isinstance(default, (list, dict, set)):
        return field(default_factory=lambda: default, metadata={"help": text}, **kwargs)
    return field(default=default, metadata={"help": text}, **kwargs)


@dataclass
class BaseConfig:
    total_steps: int = doc("gradient steps of the whole run", 100_000)
    batch_size: int = doc("transitions per gradient step", 256)
    gamma: float = doc("discount factor", 0.99)

    def validate(self) -> None:
        if self.total_steps < 1:
            raise ValueError(f"total_steps must be >= 1, got {self.total_steps}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma} (1 - gamma divides the cost thresholds)")
        # Conventions every algorithm's fields follow: `lr` / `*_lr` are learning rates, `hidden` /
        # `*_hidden` layer widths.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if (f.name == "lr" or f.name.endswith("_lr")) and isinstance(value, float) and not (
                    math.isfinite(value) and value >= 0):  # 0 freezes a network (tests do)
                raise ValueError(f"{f.name} must be a finite learning rate >= 0, got {value}")
            if (f.name == "hidden" or f.name.endswith("_hidden")) and isinstance(value, int) and value < 1:
                raise ValueError(f"{f.name} must be a layer width >= 1, got {value}")


def _typed(owner: str, name: str, default: Any, value: Any) -> Any:
    """An override checked against its default's type: a boolean takes only true/false, an integer
    only a whole number, a float any number but NaN (ints become floats, as TOML and the CLI write 5
    for 5.0), a string a string (or a number, kept as its text). Options whose default is None are
    not checked."""
    def refuse(kind: str) -> ValueError:
        return ValueError(f"option {name!r} of {owner} takes {kind}, got {value!r} ({type(value).__name__})")

    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise refuse("true or false")
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise refuse("a whole number")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise refuse("a number")
        if math.isnan(value):
            raise refuse("a number (not NaN)")
        return float(value)
    elif isinstance(default, str):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return repr(value)  # options like O3SRL's eta take a name or a number written as text
        if not isinstance(value, str):
            raise refuse("a string")
    return value


def config_dict(config) -> dict:
    return dataclasses.asdict(config)


def config_hash(config) -> str:
    blob = json.dumps(config_dict(config), sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def config_help(cls) -> list[dict]:
    return [{"name": f.name, "default": f.default if f.default is not dataclasses.MISSING else None,
             "type": str(f.type), "help": f.metadata.get("help", "")} for f in dataclasses.fields(cls)]


def make_config(cls, overrides: dict | None = None):
    """Build a config from defaults plus overrides; unknown keys fail naming the valid ones."""
    overrides = dict(overrides or {})
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in overrides if k not in names]
    if unknown:
        from o3bench.tasks.spec import closest

        k = unknown[0]
        raise ValueError(f"unknown option {k!r} for {cls.__name__}: {closest(k, list(names))}")
    for k, v in list(overrides.items()):
        overrides[k] = _typed(cls.__name__, k, names[k].default, v)
    cfg = cls(**overrides)
    cfg.validate()
    return cfg


@dataclass(frozen=True)
class TaskContext:
    """What an algorithm may know of the task: dimensions, horizon, the cost limit and reference data."""

    task_id: str
    obs_dim: int
    act_dim: int
    episode_len: int
    cost_limit: float
    reward_range: tuple[float, float] | None = None  # DSRL (R_min, R_max), for fixed feedback bounds


@dataclass
class BudgetState:
    """Where an episode stands: budget-conditioned methods read it, others ignore it."""

    step: int
    cost_so_far: float
    cost_limit: float
    episode_len: int

    @property
    def remaining(self) -> float:
        return self.cost_limit - self.cost_so_far


class NonFiniteLoss(RuntimeError):
    """A loss became NaN or infinite; the cell fails with this reason. ``step``: the gradient step
    (1-based) whose update gave it, where the raiser knows it (the harness fills it in)."""

    def __init__(self, message: str, step: int | None = None) -> None:
        super().__init__(message)
        self.step = step


class Algorithm:
    """Base class; subclasses set ``name`` and ``Config`` and implement ``update`` and ``policy``."""

    name: ClassVar[str]
    description: ClassVar[str] = ""  # one line for `o3bench algorithms`
    # Options the contract suite (o3bench.testing) sets on top of its few-steps config, for a method
    # whose config is invalid that small (le2019 splits its steps over rounds).
    contract_options: ClassVar[dict] = {}
    Config: ClassVar[type] = BaseConfig
    # The published per-task hyperparameters, {task id: {option: value}}, applied over the Config's
    # defaults and under a suite's or the command line's options (``Cell.resolved_config``).
    task_defaults: ClassVar[dict[str, dict]] = {}
    cost_limit_in_training: ClassVar[bool] = True  # False for methods that train once for all limits
    devices: ClassVar[tuple[str, ...]] = ("cpu",)  # device types the implementation runs on (bench.devices)
    device: torch.device = torch.device("cpu")  # where the networks live (``to``)

    def __init__(self, config, ctx: TaskContext, seed: int) -> None:
        self.config = config
        self.ctx = ctx
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)
        self.steps_done = 0

    def prepare(self, data: TransitionData) -> TransitionData:
        """Choose the training data (e.g. BC-Safe's filter) and fit data statistics."""
        return data

    def update(self, batch: Batch) -> dict[str, float]:
        raise NotImplementedError

    def begin_episode(self, episode_seed: int) -> None:
        """Called by the evaluator before each episode (mixture policies draw their member here)."""

    def act(self, obs: np.ndarray, budget: BudgetState | None = None) -> np.ndarray:
        raise NotImplementedError

    # -- batched evaluation: several episodes stepped together, one policy call per step --

    def begin_episodes(self, episode_seeds: Sequence[int]) -> None:
        """Called by the batched evaluator before a batch of episodes: row i of the following
        ``act_batch`` calls plays the episode seeded ``episode_seeds[i]``. A policy that draws noise
        per episode keeps one generator per row, seeded as ``begin_episode`` seeds its one, so an
        episode's actions do not depend on which episodes share its batch."""

    def act_batch(self, obs: np.ndarray, budgets: Sequence[BudgetState],
                  rows: Sequence[int] | None = None) -> np.ndarray:
        """(N, obs_dim) states -> (N, act_dim) actions, one per running episode. ``rows[j]``: which
        of the episodes begun by ``begin_episodes`` row j of ``obs`` is (None: all, in order); rows
        leave as their episodes end. The default asks ``act`` row by row (plugins keep working)."""
        return np.stack([np.asarray(self.act(o, b), dtype=np.float32) for o, b in zip(obs, budgets)])

    @classmethod
    def evaluates_in_batches(cls) -> bool:
        """Whether the evaluator may step several episodes at once. A class that keeps per-episode
        state (it overrides ``begin_episode``) but not per row (``begin_episodes``) is evaluated one
        episode at a time, so its numbers stay those of the sequential evaluator."""
        return cls.begin_episode is Algorithm.begin_episode or cls.begin_episodes is not Algorithm.begin_episodes

    def to(self, device: str | torch.device) -> "Algorithm":
        """Move the networks to ``device`` (after ``prepare``). The harness calls it before loading a
        checkpoint, so optimiser states load onto the device, and again after, for ``move_tensors``.
        A device type outside ``devices`` is refused."""
        device = torch.device(device)
        if device.type not in self.devices and not (device.type == STANDIN_DEVICE and "cuda" in self.devices):
            raise ValueError(f"{self.name} runs on {' or '.join(self.devices)} only, not {device.type}")
        move_modules(self.modules(), device)
        self.device = device
        self.move_tensors(device)
        return self

    def move_tensors(self, device: torch.device) -> None:
        """Move tensors held outside ``modules`` (data statistics, constants) to ``device``."""

    def modules(self) -> dict[str, torch.nn.Module | torch.optim.Optimizer]:
        """Networks and optimisers whose state makes up a checkpoint."""
        return {}

    def extra_state(self) -> dict[str, Any]:
        """Non-module state (tensors, numbers, lists of numbers) for the checkpoint."""
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    def report(self) -> dict[str, Any]:
        """Algorithm-specific results stored with the record (e.g. O3SRL's per-round log)."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {
            "modules": {k: m.state_dict() for k, m in self.modules().items()},
            "generator": self.generator.get_state(),
            "steps_done": self.steps_done,
            "extra": self.extra_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        mods = self.modules()
        missing = set(mods) - set(state["modules"])
        if missing:
            raise ValueError(f"checkpoint lacks module(s) {', '.join(sorted(missing))}")
        for k, m in mods.items():
            m.load_state_dict(state["modules"][k])
        self.generator.set_state(state["generator"])
        self.steps_done = int(state["steps_done"])
        self.load_extra_state(state["extra"])

    @staticmethod
    def check_finite(**losses: torch.Tensor) -> dict[str, float]:
        """The losses as numbers, raising NonFiniteLoss on a NaN or an infinity. A tensor on a device
        other than the CPU is returned as it is (detached): reading it would wait for the device
        every step, so the harness reads a hundred steps' metrics at once and checks them then
        (``bench.cell.read_metrics``), naming the step that went wrong all the same."""
        out = {}
        for k, v in losses.items():
            if isinstance(v, torch.Tensor) and v.device.type != "cpu":
                out[k] = v.detach()
                continue
            x = float(v)
            if not np.isfinite(x):
                raise NonFiniteLoss(f"{k} became {x}")
            out[k] = x
        return out
