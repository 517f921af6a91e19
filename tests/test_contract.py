"""The contract suite (o3bench.testing) on every built-in algorithm, and on broken algorithms, each
of which must fail exactly the check named for its fault."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench.algorithms.bc import BCAll
from o3bench.testing import CHECKS, ContractError, check, run_all


@pytest.mark.parametrize("check_name", CHECKS)
@pytest.mark.parametrize("algorithm", algorithms.builtin_names())
def test_every_builtin_passes_the_contract(algorithm, check_name):
    check(algorithm, check_name)


class NaNUpdate(BCAll):
    name = "broken_nan"

    def update(self, batch):
        super().update(batch)
        return self.check_finite(bc_loss=torch.tensor(float("nan")))


class NaNMetric(BCAll):
    """Returns a NaN metric instead of raising: the suite still sees it."""
    name = "broken_nan_metric"

    def update(self, batch):
        return {**super().update(batch), "q": float("nan")}


class WrongShape(BCAll):
    name = "broken_shape"

    def act(self, obs, budget=None):
        return np.concatenate([super().act(obs, budget), [0.0]])


class OutOfBounds(BCAll):
    name = "broken_bounds"

    def act(self, obs, budget=None):
        return 3.0 * np.ones(self.ctx.act_dim, dtype=np.float32)

    def act_batch(self, obs, budgets=None, rows=None):
        return 3.0 * np.ones((len(obs), self.ctx.act_dim), dtype=np.float32)


class NonRestoring(BCAll):
    name = "broken_restore"

    def load_state_dict(self, state):
        pass  # the checkpoint is ignored: a resumed cell would restart from scratch


class UnsavedActingCopy(BCAll):
    """Acts with a copy of the actor refreshed after every update (an inference copy) that its
    checkpoint leaves out: right after a restore it acts with the copy's initial weights."""
    name = "broken_acting_copy"

    def prepare(self, data):
        data = super().prepare(data)
        self.acting = copy.deepcopy(self.actor)
        return data

    def update(self, batch):
        out = super().update(batch)
        self.acting.load_state_dict(self.actor.state_dict())
        return out

    def act(self, obs, budget=None):
        with torch.no_grad():
            return self.acting(torch.as_tensor(np.asarray(obs, dtype=np.float32)).unsqueeze(0))[0].numpy()

    def act_batch(self, obs, budgets=None, rows=None):
        return np.stack([self.act(o) for o in obs])


class RunningMetric(BCAll):
    """Reports a running mean of its loss whose state the checkpoint leaves out: a resumed cell's
    learning curve would restart it."""
    name = "broken_running_metric"

    def update(self, batch):
        out = super().update(batch)
        self.total = getattr(self, "total", 0.0) + out["bc_loss"]
        return {**out, "mean_loss": self.total / self.steps_done}


class UnsavedOptimizer(BCAll):
    """Checkpoints the actor but not Adam's moments: a resumed run takes different steps."""
    name = "broken_optimizer"

    def modules(self):
        return {"actor": self.actor}


class BudgetMutating(BCAll):
    name = "broken_budget"

    def act(self, obs, budget=None):
        if budget is not None:
            budget.cost_so_far = 0.0  # "forgets" the cost already spent
        return super().act(obs, budget)


class BatchDisagrees(BCAll):
    name = "broken_batch"

    def act_batch(self, obs, budgets=None, rows=None):
        return np.clip(super().act_batch(obs, budgets, rows) + 0.1, -1, 1)


class Unseeded(BCAll):
    name = "broken_seed"

    def prepare(self, data):
        data = super().prepare(data)
        torch.nn.init.normal_(self.actor.net[0].weight)  # the global RNG, not the cell's seed
        return data


class LimitLeaks(BCAll):
    """Claims to train once for every limit, but its model depends on the limit."""
    name = "broken_limit"

    def prepare(self, data):
        data = super().prepare(data)
        with torch.no_grad():
            self.actor.net[0].bias.add_(self.ctx.cost_limit)
        return data


def _bc_step(algo: BCAll, batch, obs: torch.Tensor, shift=0.0) -> dict:
    """BC-All's step on states ``obs`` (the batch's, or altered), its prediction shifted by ``shift``."""
    pred = algo.actor((obs - algo.obs_mean) / algo.obs_std) + shift
    loss = torch.nn.functional.mse_loss(pred, batch.actions)
    algo.opt.zero_grad(set_to_none=True)
    loss.backward()
    algo.opt.step()
    return algo.check_finite(bc_loss=loss.detach())


class CPUTensorInUpdate(BCAll):
    """Declares cuda but adds a tensor made on the CPU to its prediction: a CUDA run would fail."""
    name = "broken_cpu_tensor"

    def update(self, batch):
        return _bc_step(self, batch, batch.obs, shift=torch.zeros(self.ctx.act_dim))


class StatsLeftBehind(BCAll):
    """Moves its networks but not its state statistics (no ``move_tensors``)."""
    name = "broken_stats_device"

    def move_tensors(self, device):
        pass


class NoiseFromTheDevice(BCAll):
    """Draws its noise on the device (the device's own random stream): a CUDA run would not draw
    what the CPU run draws from the same seed."""
    name = "broken_device_noise"

    def update(self, batch):
        return _bc_step(self, batch, batch.obs + 0.1 * torch.randn(batch.obs.shape, device=batch.obs.device))


class MetricFromTheDeviceRNG(BCAll):
    """Trains and acts as BC-All does, but reports a metric with noise from the global RNG of the
    tensors' device: only the comparison of the device's update metrics with the CPU's sees it."""
    name = "broken_device_metric"

    def update(self, batch):
        out = super().update(batch)
        return {**out, "noisy": out["bc_loss"] + float(torch.rand((), device=batch.obs.device))}


class TaskDefaultsUnderDSRLsId(BCAll):
    """Publishes a per-task value under DSRL's id, which no cell carries: it would never apply."""
    name = "broken_task_id"
    task_defaults = {"OfflineCarRun-v0": {"batch_size": 1024}}


class TaskDefaultsMisspelt(BCAll):
    """Publishes a per-task value for an option its config does not have."""
    name = "broken_task_option"
    task_defaults = {"CarRun": {"batchsize": 1024}}


ALL_BUT_BUILDS = set(CHECKS) - {"builds"}


@pytest.mark.parametrize("broken, fails, failed_checks", [
    # a NaN loss stops every check that trains, each reporting it under update_finite
    (NaNUpdate, "update_finite", ALL_BUT_BUILDS),
    (NaNMetric, "update_finite", {"update_finite"}),
    (WrongShape, "action_shape", {"action_shape", "budget_state"}),
    (OutOfBounds, "action_bounds", {"action_bounds"}),
    (NonRestoring, "save_restore", {"save_restore", "device"}),  # the device's checkpoint too
    (UnsavedActingCopy, "save_restore", {"save_restore", "device"}),
    (RunningMetric, "save_restore", {"save_restore"}),
    (UnsavedOptimizer, "save_restore", {"save_restore", "device"}),  # not moved either
    (BudgetMutating, "budget_state", {"budget_state"}),
    (BatchDisagrees, "budget_state", {"budget_state"}),
    (Unseeded, "deterministic", {"deterministic", "limit_agnostic", "device"}),
    (LimitLeaks, "limit_agnostic", {"limit_agnostic"}),
    (CPUTensorInUpdate, "device", {"device"}),
    (StatsLeftBehind, "device", {"device"}),
    (NoiseFromTheDevice, "device", {"device", "deterministic", "limit_agnostic", "save_restore"}),  # unseeded noise
    (MetricFromTheDeviceRNG, "device", {"device", "deterministic", "save_restore"}),
    (TaskDefaultsUnderDSRLsId, "builds", {"builds"}),
    (TaskDefaultsMisspelt, "builds", {"builds"}),
])
def test_a_broken_algorithm_fails_its_named_check(broken, fails, failed_checks):
    with pytest.raises(ContractError) as caught:
        check(broken, fails)
    assert caught.value.check == fails and f"'{fails}'" in str(caught.value)
    outcome = run_all(broken)
    assert {name for name, message in outcome.items() if message is not None} == failed_checks, outcome


def test_the_unbroken_base_of_the_broken_ones_passes():
    assert run_all(BCAll) == {name: None for name in CHECKS}


def test_an_unknown_check_is_refused_with_the_list():
    with pytest.raises(KeyError, match="action_shape"):
        check("bc_all", "acton_shape")


def test_a_cpu_only_algorithm_passes_the_device_check_without_moving():
    class CPUOnly(StatsLeftBehind):
        name = "cpu_only_stats"
        devices = ("cpu",)

    check(CPUOnly, "device")  # the same fault, but the class does not claim another device
