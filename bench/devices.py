"""Where a run's tensors live: ``--device cpu|cuda|auto``, decided once in the driver, before any
cell runs.

``cpu`` is the default and the tested path. ``cuda`` needs a CUDA device and algorithms that run on
one (``Algorithm.devices``); otherwise it is refused with the reason. ``auto`` is ``cuda`` where
both hold, else ``cpu``: it never refuses.
"""

from __future__ import annotations

from typing import Iterable

import torch

from o3bench import algorithms

CHOICES = ("cpu", "cuda", "auto")


class DeviceUnavailable(ValueError):
    """The requested device cannot run this grid (the CLI prints it and exits with status 2)."""


def cuda_available() -> bool:
    return torch.cuda.is_available()


def resolve_device(requested: str, algorithm_names: Iterable[str]) -> str:
    """'cpu' | 'cuda' | 'auto' -> the device type every cell of the run uses ('cpu' or 'cuda')."""
    if requested not in CHOICES:
        raise DeviceUnavailable(f"--device {requested!r} is not one of {', '.join(CHOICES)}")
    if requested == "cpu":
        return "cpu"
    names = sorted(set(algorithm_names))
    cpu_only = [n for n in names if "cuda" not in algorithms.get(n).devices]
    if requested == "auto":
        return "cuda" if cuda_available() and not cpu_only else "cpu"
    if not cuda_available():
        build = f"CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
        raise DeviceUnavailable(f"--device cuda: no CUDA device is available (torch {torch.__version__}, {build}); "
                                f"use --device cpu, or auto to take CUDA only where there is one")
    if cpu_only:
        raise DeviceUnavailable(f"--device cuda: {', '.join(cpu_only)} run(s) on the CPU only so far "
                                f"(Algorithm.devices); use --device cpu or auto")
    return "cuda"


def step_boundary(device: str | torch.device) -> None:
    """The end of a gradient step on ``device``. A lazy-tensor device (o3bench.testing's stand-in)
    records operations and runs them when a value is read; here it runs what is pending, so the
    next step starts from computed weights instead of re-running a graph that grows with every
    step. CPU and CUDA run eagerly: nothing to do."""
    if torch.device(device).type == "lazy":
        from torch import _lazy

        _lazy.mark_step()


def synchronize(device: str | torch.device) -> None:
    """Wait until the work queued on ``device`` is done, before a clock is read: CUDA runs its kernels
    asynchronously, a lazy-tensor device runs what it has recorded. The CPU is done already."""
    kind = torch.device(device).type
    if kind == "cuda":
        torch.cuda.synchronize(device)
    elif kind == "lazy":
        from torch import _lazy

        step_boundary(device)
        _lazy.wait_device_ops()


# ---------------------------------------------------------------- numeric precision of training
PRECISIONS = ("float32", "bf16")


def check_precision(precision: str) -> None:
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r} is not one of {', '.join(PRECISIONS)}")


def training_precision(precision: str, device: str = "cpu"):
    """The context the gradient steps run in: float32 (nothing), or bf16 autocast on the device
    (matrix products in bfloat16 with float32 accumulation where the kernels allow; the weights,
    optimiser states and losses stay float32). A CPU with AMX or AVX512-BF16 runs these products
    several times faster than float32 (docs/performance.md, "bf16"); without them bf16 is slower."""
    import contextlib

    check_precision(precision)
    if precision == "float32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16)


def cpu_has_bf16() -> bool | None:
    """Whether the CPU multiplies bfloat16 natively (AMX or AVX512-BF16 in /proc/cpuinfo's flags);
    None where the flags cannot be read."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), None)
    except OSError:
        return None
    return None if flags is None else bool({"amx_bf16", "avx512_bf16"} & set(flags))
