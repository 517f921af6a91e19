"""``o3bench new-algorithm NAME``: write a minimal working algorithm plugin package.

The package registers its algorithm through an entry point of the ``o3bench.algorithms`` group,
so once installed (``pip install -e DIR``) ``o3bench run --algorithms NAME`` finds it, in spawned
workers and Ray tasks alike, without any edit to o3bench. Its algorithm is behaviour cloning of
the transitions whose step cost is at most ``max_step_cost`` (a working starting point: replace
``prepare``, ``update`` and ``act`` with your method), and its test runs o3bench's contract suite.
"""

from __future__ import annotations

import keyword
import re
from pathlib import Path
from string import Template

from o3bench import algorithms

NAME_RULE = re.compile(r"[a-z][a-z0-9_]*")

PYPROJECT = Template('''\
[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "$dist"
version = "0.1.0"
description = "$cls: an offline safe RL algorithm for o3bench"
requires-python = ">=3.11"
dependencies = ["o3bench"]

# This line is the whole registration: o3bench reads the entry points of every installed package.
[project.entry-points."o3bench.algorithms"]
$name = "$package.algorithm:$cls"

[tool.setuptools]
packages = ["$package"]
''')

INIT = Template('''\
"""$cls, an o3bench algorithm plugin (entry point `$name` in pyproject.toml)."""
''')

ALGORITHM = Template('''\
"""$cls: behaviour cloning of the dataset's low-cost transitions (a starting point to replace).

o3bench drives it (o3bench.algorithms.base.Algorithm): it builds the class with the task's
dimensions and cost limit (`self.ctx`), calls `prepare` once with the dataset, `update` once per
gradient step with a sampled batch, checkpoints `modules()` and `extra_state()`, and evaluates
`act(obs, budget)`. `budget.remaining` is the cost left in the episode, for methods that use it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from o3bench.algorithms.base import Algorithm, BaseConfig, BudgetState, doc
from o3bench.algorithms.core import device
from o3bench.algorithms.core.networks import DeterministicActor
from o3bench.algorithms.core.sampling import Batch, TransitionData


@dataclass
class ${cls}Config(BaseConfig):
    # Every field is an option: `o3bench run --set $name.hidden=128`, or a suite's
    # [algorithm_config.$name] table. BaseConfig brings total_steps, batch_size and gamma.
    hidden: int = doc("width of the actor's two hidden layers", 256)
    lr: float = doc("Adam learning rate", 1e-3)
    max_step_cost: float = doc("clone only transitions whose step cost is at most this", 0.0)


class $cls(Algorithm):
    name = "$name"  # must equal the entry point's name
    description = "behaviour cloning of the transitions with step cost <= max_step_cost"
    Config = ${cls}Config
    # False: the model does not depend on the cost limit, so the grid trains it once per
    # (task, seed) and evaluates it at every limit. Set True if training reads self.ctx.cost_limit.
    cost_limit_in_training = False
    # Runs on CUDA too: `to` moves modules(); states come in through device.states and actions go
    # out through device.to_numpy (noise, if any: device.normal with self.generator). The contract
    # check "device" holds it to that on a stand-in device, without a GPU.
    devices = ("cpu", "cuda")

    def prepare(self, data: TransitionData) -> TransitionData:
        keep = data.costs.cpu().numpy() <= self.config.max_step_cost
        if not keep.any():
            raise ValueError(f"{self.name}: no transition has step cost <= {self.config.max_step_cost}")
        with torch.random.fork_rng():  # the networks' initial weights follow the cell's seed
            torch.manual_seed(self.seed)
            self.actor = DeterministicActor(self.ctx.obs_dim, self.ctx.act_dim, self.config.hidden)
        self.opt = torch.optim.Adam(self.actor.parameters(), lr=self.config.lr)
        return data if keep.all() else data.subset(keep)

    def update(self, batch: Batch) -> dict[str, float]:
        loss = F.mse_loss(self.actor(batch.obs), batch.actions)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.steps_done += 1
        return self.check_finite(bc_loss=loss.detach())  # a NaN fails the cell with its step

    @torch.no_grad()
    def act(self, obs: np.ndarray, budget: BudgetState | None = None) -> np.ndarray:
        return device.to_numpy(self.actor(device.states(obs, self.device).unsqueeze(0))[0])

    def modules(self) -> dict:
        return {"actor": self.actor, "opt": self.opt}
''')

TEST = Template('''\
"""o3bench's contract suite on $name: run with `python -m pytest`."""

import pytest

from o3bench.testing import CHECKS, check


@pytest.mark.parametrize("check_name", CHECKS)
def test_contract(check_name):
    check("$name", check_name)
''')

README = Template('''\
# $dist

An algorithm plugin for [o3bench](https://pypi.org/project/o3bench/): `$name`.

    pip install -e .                                  # registers the entry point
    o3bench algorithms                                # lists $name (plugin)
    o3bench run --suite quick --algorithms $name,bc_all --steps 2000 --store runs/$name.sqlite
    o3bench leaderboard --store runs/$name.sqlite
    python -m pytest                                  # o3bench's contract suite on $name

The algorithm lives in `$package/algorithm.py`; o3bench's guide "Adding an algorithm" explains
the interface, how the cost limit reaches an algorithm, and how to add a suite.
''')


class ScaffoldError(ValueError):
    """A plugin cannot be written as asked; the message names the fix."""


def class_name(name: str) -> str:
    return "".join(part.capitalize() for part in name.split("_") if part)


def check_name(name: str) -> None:
    if not NAME_RULE.fullmatch(name) or keyword.iskeyword(name):
        raise ScaffoldError(f"algorithm name {name!r}: use lower case letters, digits and underscores, "
                            f"starting with a letter (e.g. my_method)")
    if name in algorithms.names():
        raise ScaffoldError(f"algorithm name {name!r} is already registered; choose another")


def new_algorithm(name: str, directory: str | Path | None = None) -> Path:
    """Write the plugin package of algorithm ``name`` into ``directory`` (default ./o3bench-NAME)."""
    check_name(name)
    dist = "o3bench-" + name.replace("_", "-")
    root = Path(directory) if directory else Path(dist)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise ScaffoldError(f"{root} exists and is not an empty folder; pass --dir to a new one")
    package = "o3bench_" + name
    fields = {"name": name, "cls": class_name(name), "dist": dist, "package": package}
    files = {
        "pyproject.toml": PYPROJECT,
        f"{package}/__init__.py": INIT,
        f"{package}/algorithm.py": ALGORITHM,
        "tests/test_contract.py": TEST,
        "README.md": README,
    }
    for rel, template in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(template.substitute(fields))
    return root


__all__ = ["new_algorithm", "ScaffoldError", "class_name", "check_name"]
