"""Tensors on the networks' device: random draws, states in and actions out.

Every random draw of an algorithm comes from a CPU ``torch.Generator`` (the cell's, checkpointed
with it) and is then moved to the device the networks live on. So a seed gives the same numbers
on every device: a CUDA run draws the noise a CPU run draws. On the CPU the move does nothing, and
a CPU run's numbers are those of a plain draw.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch


def normal(shape: Sequence[int], generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    """Standard normal noise of ``shape`` on ``device``."""
    return torch.randn(tuple(shape), generator=generator).to(device)


def uniform(shape: Sequence[int], generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    """Uniform noise on [0, 1) of ``shape`` on ``device``."""
    return torch.rand(tuple(shape), generator=generator).to(device)


def integers(high: int, shape: Sequence[int], generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    """Integers uniform on 0 … high − 1 of ``shape`` on ``device``."""
    return torch.randint(high, tuple(shape), generator=generator).to(device)


def permutation(n: int, generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    """A random permutation of 0 … n − 1 on ``device``."""
    return torch.randperm(n, generator=generator).to(device)


def states(obs, device: torch.device) -> torch.Tensor:
    """Observations (an array, one state or a batch) as float32 on ``device``."""
    return torch.as_tensor(np.asarray(obs, dtype=np.float32), device=device)


def to_numpy(x: torch.Tensor) -> np.ndarray:
    """A tensor from any device as a numpy array (the evaluator steps numpy environments)."""
    return x.detach().cpu().numpy()


def state_on_cpu(obj):
    """A state (nested dicts, lists and tuples of tensors) with every tensor on the CPU: a checkpoint
    written on any device reads on a machine without it. On the CPU, the same tensors."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: state_on_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(state_on_cpu(v) for v in obj)
    return obj


def move_modules(modules: dict, device: torch.device | str) -> None:
    """Move the networks among ``modules`` to ``device`` and point the optimisers among them at the
    moved parameters, their states (moments, step counts) cast as ``load_state_dict`` casts them.

    On a device without fused optimiser kernels a fused optimiser steps with the foreach ones.

    Why the optimisers are re-pointed: ``Module.to`` keeps a parameter object only where the device's
    tensors can take a CPU tensor's place (CUDA's can); elsewhere (the lazy stand-in, some plugins'
    devices) it makes new parameters, and an optimiser built before the move would go on stepping
    the old CPU copies."""
    optimisers = [m for m in modules.values() if isinstance(m, torch.optim.Optimizer)]
    states = [opt.state_dict() for opt in optimisers]  # indexed by position, not by parameter object
    moved: dict[int, torch.nn.Parameter] = {}
    for module in modules.values():
        if isinstance(module, torch.nn.Module):
            before = list(module.parameters())
            module.to(device)
            moved.update({id(old): new for old, new in zip(before, module.parameters())})
    fused_kernels = torch.device(device).type in _devices_with_fused_kernels()
    for opt, state in zip(optimisers, states):
        for group in opt.param_groups:
            group["params"] = [moved.get(id(p), p) for p in group["params"]]
        opt.load_state_dict(state)
        if not fused_kernels:  # a device without fused kernels takes the same step with the foreach ones
            for group in opt.param_groups:
                if group.get("fused"):
                    group["fused"] = None


def _devices_with_fused_kernels() -> list[str]:
    from torch.optim.optimizer import _get_fused_kernels_supported_devices

    return _get_fused_kernels_supported_devices()
