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
