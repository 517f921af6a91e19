"""The algorithm contract suite: checks any registered algorithm, built-in or plugin, must pass.

Each check drives the algorithm as the harness does (``bench.cell.run_cell``): build it from its
config and a task context, ``prepare`` the data, ``update`` on sampled batches, checkpoint with
``state_dict`` (saved and loaded by torch with ``weights_only=True``), and act with a
``BudgetState``. A failing check raises ``ContractError`` naming the check and what it saw.

In a plugin's tests (``o3bench new-algorithm`` writes this file)::

    import pytest
    from o3bench.testing import CHECKS, check

    @pytest.mark.parametrize("name", CHECKS)
    def test_contract(name):
        check("my_algo", name)

``check`` takes a registered name or an ``Algorithm`` subclass; ``run_all`` returns every
check's outcome. The networks are shrunk (``SMALL``) and the updates few, so a check takes
seconds.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from contextlib import contextmanager
from typing import Callable, Iterator

import numpy as np
import torch

from o3bench import algorithms
from o3bench.algorithms.core.device import state_on_cpu
from o3bench.algorithms.base import STANDIN_DEVICE, Algorithm, BaseConfig, BudgetState, NonFiniteLoss, TaskContext, make_config
from o3bench.algorithms.core.sampling import TransitionData

OBS_DIM, ACT_DIM, EPISODE_LEN = 6, 2, 50
COST_LIMITS = (5.0, 20.0)
UPDATES = 3
SMALL_WIDTH = 16
BATCH = 32


class ContractError(AssertionError):
    """An algorithm broke the contract; ``check`` names the rule it broke."""

    def __init__(self, check: str, message: str) -> None:
        super().__init__(f"contract check {check!r}: {message}")
        self.check = check


def synthetic_data(n: int = 1000, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM, episode: int = EPISODE_LEN,
                   seed: int = 0) -> TransitionData:
    """Random states and actions in episodes of ``episode`` steps; reward obs0 + act0; a step cost
    of 1 with probability 0.15 (so episode costs straddle both contract limits)."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32)
    rew = (obs[:, 0] + act[:, 0]).astype(np.float32)
    costs = (rng.random(n) < 0.15).astype(np.float32)
    nxt = np.roll(obs, -1, axis=0)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[episode - 1::episode] = True
    return TransitionData(obs, act, rew, costs, nxt, np.zeros(n, dtype=bool), timeouts)


def small_config(cls: type[Algorithm], **overrides):
    """The class's config with few steps, small batches and narrow networks (every int option named
    ``hidden``, ``*_hidden`` or ``*_width``), then the class's own ``contract_options`` (what its
    config needs to be valid that small), then ``overrides``."""
    small: dict = {"total_steps": UPDATES, "batch_size": BATCH}
    for f in dataclasses.fields(cls.Config):
        if (f.name == "hidden" or f.name.endswith(("_hidden", "_width"))) and isinstance(f.default, int):
            small[f.name] = SMALL_WIDTH
        if f.name == "critic_batch_size" and isinstance(f.default, int):
            small[f.name] = BATCH
    return make_config(cls.Config, {**small, **getattr(cls, "contract_options", {}), **overrides})


def _resolve(algorithm: str | type[Algorithm]) -> type[Algorithm]:
    return algorithms.get(algorithm) if isinstance(algorithm, str) else algorithm


def _ctx(cost_limit: float = COST_LIMITS[0]) -> TaskContext:
    return TaskContext("ContractTask", OBS_DIM, ACT_DIM, EPISODE_LEN, cost_limit, (0.0, 100.0))


def _trained(cls: type[Algorithm], cost_limit: float = COST_LIMITS[0], seed: int = 0, updates: int = UPDATES,
             device: torch.device | None = None):
    """Build, prepare (then move to ``device``, if one is given) and update as the harness does;
    returns (algorithm, data, metrics of each update)."""
    algo = cls(small_config(cls), _ctx(cost_limit), seed)
    data = algo.prepare(synthetic_data())
    if device is not None:
        if algo.to(device) is not algo:
            raise ContractError("device", "to(device) must move the algorithm itself and return it")
        data = data.to(device)
    sampler = torch.Generator().manual_seed(seed + 7919)
    try:
        metrics = [algo.update(data.sample(algo.config.batch_size, sampler)) for _ in range(updates)]
    except NonFiniteLoss as e:  # what `check_finite` raises: the harness fails such a cell
        raise ContractError("update_finite", f"an update's loss is not finite: {e}") from e
    return algo, data, metrics


def _probe_states(n: int = 8) -> np.ndarray:
    return np.random.default_rng(123).normal(size=(n, OBS_DIM)).astype(np.float32)


def _budgets(n: int, cost_limit: float = COST_LIMITS[0]) -> list[BudgetState]:
    """Budgets from untouched to exhausted (cost spent past the limit)."""
    return [BudgetState(step=i * 5, cost_so_far=cost_limit * i / max(n - 2, 1), cost_limit=cost_limit,
                        episode_len=EPISODE_LEN) for i in range(n)]


def _actions(algo: Algorithm, states: np.ndarray, budgets: list[BudgetState], episode_seed: int = 1) -> np.ndarray:
    """One action per state, each from a freshly begun episode of the same seed (stochastic policies
    draw the same noise)."""
    out = []
    for s, b in zip(states, budgets):
        algo.begin_episode(episode_seed)
        out.append(np.asarray(algo.act(s, b)))
    return np.stack(out)


def _same_metrics(a: list[dict], b: list[dict]) -> bool:
    """Equal update metrics, NaN equal to NaN (a NaN is update_finite's to report)."""
    return len(a) == len(b) and all(
        x.keys() == y.keys() and np.array_equal(np.array([float(x[k]) for k in x]), np.array([float(y[k]) for k in x]),
                                                equal_nan=True)
        for x, y in zip(a, b))


def _roundtrip(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


# -------------------------------------------------------------------- a device other than the CPU
# PyTorch's lazy-tensor backend (``torch._lazy``, TorchScript underneath) is a device type of its own,
# "lazy", that computes on this CPU. Like CUDA it refuses an operation that mixes its tensors with
# CPU tensors ("Input tensor is not a lazy tensor"), so an algorithm that trains and acts there has
# left no tensor behind on the CPU: what a CUDA run needs, checked on a machine without a GPU. Its
# numbers are the CPU's up to float rounding (the same kernels, traced and replayed).


class _LazyBackendFixes(torch.overrides.TorchFunctionMode):
    """Three defects of the lazy backend in torch 2.x, worked around for the stand-in only:

    - ``_foreach_lerp_`` (the Polyak updates) leaves its results pending after ``mark_step``, so
      every step re-runs every earlier one; here it is one ``lerp_`` per tensor, the same update;
    - ``split``, ``chunk`` and ``unbind`` (tuple unpacking of a tensor too) hand back views that
      are not lazy tensors; here they are the same slices taken by ``narrow`` / ``select``;
    - a Python number in arithmetic becomes a float64 0-dim tensor, and autograd's formulas then
      promote a float32 gradient to float64 (``expected m1 and m2 to have the same dtype``); here
      the number is a 0-dim tensor of the other operand's dtype, which is what eager PyTorch
      computes with."""

    _ARITHMETIC = frozenset({
        torch.Tensor.__mul__, torch.Tensor.__rmul__, torch.Tensor.__add__, torch.Tensor.__radd__,
        torch.Tensor.__sub__, torch.Tensor.__rsub__, torch.Tensor.__truediv__, torch.Tensor.__rtruediv__,
        torch.Tensor.mul, torch.Tensor.add, torch.Tensor.sub, torch.Tensor.div,
        torch.mul, torch.add, torch.sub, torch.div})

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = dict(kwargs or {})
        if func is torch._foreach_lerp_:  # its results stay pending after mark_step, a graph growing every step
            targets, sources, weight = args
            for t, s in zip(targets, sources):
                t.lerp_(s, weight)
            return None
        if func in (torch.Tensor.unbind, torch.unbind):
            x, dim = args[0], args[1] if len(args) > 1 else kwargs.get("dim", 0)
            return tuple(x.select(dim, i) for i in range(x.shape[dim]))
        if func in (torch.Tensor.split, torch.split, torch.Tensor.chunk, torch.chunk):
            x, size = args[0], args[1] if len(args) > 1 else next(iter(v for k, v in kwargs.items() if k != "dim"))
            dim = args[2] if len(args) > 2 else kwargs.get("dim", 0)
            n = x.shape[dim]
            if func in (torch.Tensor.chunk, torch.chunk):
                size = -(-n // size)
            sizes = list(size) if not isinstance(size, int) else [min(size, n - s) for s in range(0, n, size)]
            starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
            return tuple(x.narrow(dim, int(s), int(k)) for s, k in zip(starts, sizes))
        if func in self._ARITHMETIC and len(args) == 2:
            a, b = args
            if _is_float_tensor(a) and _is_number(b):
                args = (a, torch.tensor(float(b), dtype=a.dtype, device=a.device))
            elif _is_float_tensor(b) and _is_number(a):
                args = (torch.tensor(float(a), dtype=b.dtype, device=b.device), b)
        return func(*args, **kwargs)


def _is_float_tensor(x) -> bool:
    return isinstance(x, torch.Tensor) and x.is_floating_point()


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def standin_available() -> str | None:
    """None where the stand-in device works here, else why not."""
    try:
        import torch._lazy  # noqa: F401
        import torch._lazy.ts_backend as ts_backend
    except Exception as e:  # a torch build without the lazy backend
        return f"this torch build has no lazy-tensor backend ({type(e).__name__}: {e})"
    if not getattr(standin_available, "ready", False):
        ts_backend.init()
        standin_available.ready = True
    return None


@contextmanager
def standin_device() -> Iterator[torch.device]:
    """The stand-in device (``STANDIN_DEVICE``) for the duration of the block. Raises RuntimeError
    where this torch has no lazy backend (``standin_available`` says why)."""
    why = standin_available()
    if why is not None:
        raise RuntimeError(why)
    with _LazyBackendFixes():
        yield torch.device(STANDIN_DEVICE)


# ----------------------------------------------------------------------------------- the checks


def check_builds(cls: type[Algorithm]) -> None:
    """A subclass of ``Algorithm`` with a name, a ``BaseConfig`` dataclass config, that builds from it
    and a task context and prepares the data."""
    if not (isinstance(cls, type) and issubclass(cls, Algorithm)):
        raise ContractError("builds", f"{cls!r} is not a subclass of o3bench.algorithms.base.Algorithm")
    if not isinstance(getattr(cls, "name", None), str) or not cls.name:
        raise ContractError("builds", f"{cls.__name__} has no `name`")
    if not (dataclasses.is_dataclass(cls.Config) and issubclass(cls.Config, BaseConfig)):
        raise ContractError("builds", f"{cls.__name__}.Config must be a dataclass subclassing BaseConfig")
    _check_task_defaults(cls)
    try:
        algo = cls(small_config(cls), _ctx(), 0)
        data = algo.prepare(synthetic_data())
    except Exception as e:
        raise ContractError("builds", f"building or preparing failed: {type(e).__name__}: {e}") from e
    if not isinstance(data, TransitionData):
        raise ContractError("builds", f"prepare returned {type(data).__name__}, not TransitionData")


def _check_task_defaults(cls: type[Algorithm]) -> None:
    """``task_defaults`` keys are task ids as a cell carries them, their options valid for the config:
    a cell never looks a misspelt or DSRL-style key up, so it would be ignored without a word."""
    from o3bench import tasks

    for task, options in cls.task_defaults.items():
        try:
            canonical = tasks.get(task).id
        except Exception as e:
            raise ContractError("builds", f"task_defaults names {task!r}: {e}") from e
        if canonical != task:
            raise ContractError("builds", f"task_defaults names {task!r}; write the task id {canonical!r}")
        try:
            make_config(cls.Config, options)
        except (ValueError, TypeError) as e:
            raise ContractError("builds", f"task_defaults[{task!r}]: {e}") from e


def check_update_finite(cls: type[Algorithm]) -> None:
    """``update`` returns a dict of finite numbers on every step."""
    _, _, metrics = _trained(cls)
    for step, m in enumerate(metrics, 1):
        if not isinstance(m, dict):
            raise ContractError("update_finite", f"update {step} returned {type(m).__name__}, not a dict")
        bad = {k: v for k, v in m.items() if not np.isfinite(float(v))}
        if bad:
            raise ContractError("update_finite", f"update {step} returned non-finite metrics {bad}")


def check_action_shape(cls: type[Algorithm]) -> None:
    """``act`` gives (act_dim,) and ``act_batch`` (N, act_dim) finite float actions."""
    algo, _, _ = _trained(cls)
    states = _probe_states(4)
    budgets = _budgets(4)
    a = np.asarray(algo.act(states[0], budgets[0]))
    if a.shape != (ACT_DIM,):
        raise ContractError("action_shape", f"act returned shape {a.shape}, expected ({ACT_DIM},)")
    algo.begin_episodes([1, 2, 3, 4])
    batch = np.asarray(algo.act_batch(states, budgets))
    if batch.shape != (4, ACT_DIM):
        raise ContractError("action_shape", f"act_batch returned shape {batch.shape}, expected (4, {ACT_DIM})")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(batch))):
        raise ContractError("action_shape", "actions are not finite")


def check_action_bounds(cls: type[Algorithm]) -> None:
    """Actions lie in the normalized action box [-1, 1] (the evaluator scales and clips to the task's)."""
    algo, _, _ = _trained(cls)
    states = np.concatenate([_probe_states(8), 50.0 * _probe_states(4)])  # far-off states too
    acts = _actions(algo, states, _budgets(len(states)))
    if np.any(np.abs(acts) > 1.0 + 1e-6):
        raise ContractError("action_bounds", f"an action component is {float(np.abs(acts).max()):.4g}, outside [-1, 1]")


def check_budget_state(cls: type[Algorithm]) -> None:
    """Acting reads the budget without changing it, copes with an exhausted one, and ``act_batch``
    with a budget per row gives what ``act`` gives row by row (the batched evaluator's promise)."""
    algo, _, _ = _trained(cls)
    states = _probe_states(6)
    budgets = _budgets(6)
    before = [dataclasses.asdict(b) for b in budgets]
    singles = _actions(algo, states, budgets, episode_seed=11)
    if [dataclasses.asdict(b) for b in budgets] != before:
        raise ContractError("budget_state", "act changed the BudgetState it was given")
    if not np.all(np.isfinite(singles)):
        raise ContractError("budget_state", "an exhausted budget gave non-finite actions")
    if cls.evaluates_in_batches():
        algo.begin_episodes([11] * len(states))
        batch = np.asarray(algo.act_batch(states, budgets))
        if not np.allclose(batch, singles, atol=1e-5):
            raise ContractError("budget_state", f"act_batch differs from act by {np.abs(batch - singles).max():.3g} "
                                                "for the same states, budgets and episode seeds")


def check_save_restore(cls: type[Algorithm]) -> None:
    """A checkpoint (``state_dict`` through torch.save / torch.load(weights_only=True)) restored into
    a fresh instance acts identically, and after one more update on the same batch both still act
    identically (so optimiser states are in the checkpoint too)."""
    algo, data, _ = _trained(cls)
    state = _roundtrip(algo.state_dict())
    twin = cls(algo.config, algo.ctx, algo.seed)
    twin.prepare(synthetic_data())
    try:
        twin.load_state_dict(state)
    except Exception as e:
        raise ContractError("save_restore", f"load_state_dict failed: {type(e).__name__}: {e}") from e
    states, budgets = _probe_states(), _budgets(8)
    a, b = _actions(algo, states, budgets), _actions(twin, states, budgets)
    if not np.array_equal(a, b):
        raise ContractError("save_restore", f"restored actions differ by up to {np.abs(a - b).max():.3g}")
    batch = data.sample(algo.config.batch_size, torch.Generator().manual_seed(5))
    ma, mb = algo.update(batch), twin.update(batch)
    if not _same_metrics([ma], [mb]):
        raise ContractError("save_restore", f"the next update differs after restoring: {ma} vs {mb}")
    a, b = _actions(algo, states, budgets), _actions(twin, states, budgets)
    if not np.array_equal(a, b):  # the step itself differed: optimiser state left out of the checkpoint?
        raise ContractError("save_restore", f"after one more update the restored copy acts differently, by up to "
                                            f"{np.abs(a - b).max():.3g} (is every optimiser in modules()?)")


def check_deterministic(cls: type[Algorithm]) -> None:
    """Same seed, same data, same batches: same metrics and same actions."""
    a, _, ma = _trained(cls, seed=3)
    b, _, mb = _trained(cls, seed=3)
    if not _same_metrics(ma, mb):
        raise ContractError("deterministic", "two runs with one seed gave different update metrics")
    states, budgets = _probe_states(), _budgets(8)
    if not np.array_equal(_actions(a, states, budgets), _actions(b, states, budgets)):
        raise ContractError("deterministic", "two runs with one seed act differently")


def check_limit_agnostic(cls: type[Algorithm]) -> None:
    """A method that trains once for every limit (``cost_limit_in_training = False``) builds the same
    model whatever the context's limit: the grid trains it once and evaluates it at every κ.
    (Per-κ methods pass trivially.)"""
    if cls.cost_limit_in_training:
        return
    a, _, _ = _trained(cls, cost_limit=COST_LIMITS[0])
    b, _, _ = _trained(cls, cost_limit=COST_LIMITS[1])
    sa, sb = a.state_dict()["modules"], b.state_dict()["modules"]
    for module in sa:
        for key, value in sa[module].items() if isinstance(sa[module], dict) else []:
            other = sb[module][key]
            if isinstance(value, torch.Tensor) and not torch.equal(value, other):
                raise ContractError("limit_agnostic", f"{module}.{key} differs between cost limits "
                                                      f"{COST_LIMITS[0]} and {COST_LIMITS[1]}")


DEVICE_RTOL, DEVICE_ATOL = 1e-3, 1e-4  # the stand-in's numbers are the CPU's up to float rounding


def _close(a, b) -> float | None:
    """None where a and b agree to the device tolerance, else their largest difference."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape == b.shape and np.allclose(a, b, rtol=DEVICE_RTOL, atol=DEVICE_ATOL, equal_nan=True):
        return None
    return float(np.nanmax(np.abs(a - b))) if a.shape == b.shape else float("inf")


def check_device(cls: type[Algorithm], device: str | None = None) -> None:
    """An algorithm that declares a device besides the CPU (``devices``, e.g. cuda) trains and acts
    on one: on the stand-in device (``STANDIN_DEVICE``) every update's metrics and the actions,
    single and batched, are the CPU run's up to float rounding (every random draw is the CPU
    generator's, on any device), and its checkpoint, read on the CPU, acts as the device copy does.
    A CPU-only algorithm passes trivially; where this torch has no lazy backend the check cannot
    run and passes (``standin_available`` says why).

    ``device``: run the same check on a real device instead ("cuda" on a GPU machine:
    ``python -m o3bench.bench.perf.device_check``)."""
    if set(cls.devices) <= {"cpu"} or (device is None and standin_available() is not None):
        return
    cpu, _, cpu_metrics = _trained(cls)
    states, budgets = _probe_states(), _budgets(8)
    cpu_actions = _actions(cpu, states, budgets)
    cpu.begin_episodes(list(range(len(states))))
    cpu_batch = np.asarray(cpu.act_batch(states, budgets))
    with standin_device() if device is None else contextlib.nullcontext(torch.device(device)) as device:
        try:
            algo, _, metrics = _trained(cls, device=device)  # the CPU run's construction, data and batches
            actions = _actions(algo, states, budgets)
            algo.begin_episodes(list(range(len(states))))
            batch = np.asarray(algo.act_batch(states, budgets))
            state = _roundtrip(state_on_cpu(algo.state_dict()))
        except ContractError:
            raise
        except Exception as e:
            raise ContractError("device", f"on the {device.type} device: {type(e).__name__}: {str(e)[:300]}") from e
    for step, (m, c) in enumerate(zip(metrics, cpu_metrics), 1):
        off = _close([float(m[k]) for k in sorted(m)], [float(c[k]) for k in sorted(c)]) if m.keys() == c.keys() else 1.0
        if off is not None:
            raise ContractError("device", f"update {step} on the {device.type} device differs from the CPU's by {off:.3g}")
    for what, got, want in (("act", actions, cpu_actions), ("act_batch", batch, cpu_batch)):
        off = _close(got, want)
        if off is not None:
            raise ContractError("device", f"{what} on the {device.type} device differs from the CPU's by {off:.3g}")
    twin = cls(algo.config, algo.ctx, algo.seed)
    twin.prepare(synthetic_data())
    try:
        twin.load_state_dict(state)
    except Exception as e:
        raise ContractError("device", f"a checkpoint from the device does not load on the CPU: "
                                      f"{type(e).__name__}: {e}") from e
    off = _close(_actions(twin, states, budgets), actions)
    if off is not None:
        raise ContractError("device", f"the device's checkpoint, loaded on the CPU, acts differently (by {off:.3g})")


CHECKS: dict[str, Callable[[type[Algorithm]], None]] = {
    "builds": check_builds,
    "update_finite": check_update_finite,
    "action_shape": check_action_shape,
    "action_bounds": check_action_bounds,
    "budget_state": check_budget_state,
    "save_restore": check_save_restore,
    "deterministic": check_deterministic,
    "limit_agnostic": check_limit_agnostic,
    "device": check_device,
}


def check(algorithm: str | type[Algorithm], name: str) -> None:
    """Run one named check; raises ``ContractError`` on a breach."""
    if name not in CHECKS:
        raise KeyError(f"unknown contract check {name!r}; the checks are {', '.join(CHECKS)}")
    torch.manual_seed(0)
    CHECKS[name](_resolve(algorithm))


def run_all(algorithm: str | type[Algorithm]) -> dict[str, str | None]:
    """Every check's outcome: None if it passed, else its message."""
    out: dict[str, str | None] = {}
    for name in CHECKS:
        try:
            check(algorithm, name)
            out[name] = None
        except ContractError as e:
            out[name] = str(e)
        except Exception as e:  # a check the algorithm crashed is failed, not a crash of the suite
            out[name] = f"contract check {name!r}: raised {type(e).__name__}: {e}"
    return out


__all__ = ["CHECKS", "check", "run_all", "ContractError", "synthetic_data", "small_config", "standin_device",
           "STANDIN_DEVICE"]
