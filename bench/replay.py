"""Re-evaluate a stored cell from its final checkpoint, optionally recording a video (GIF).

The checkpoint is loaded with ``weights_only=True``; the dataset is only re-read to rebuild the
algorithm's data-dependent parts (state statistics, BC-Safe's filter), by the cell's own
``build_algorithm``, exactly as in training.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from o3bench import algorithms, tasks
from o3bench.algorithms.base import BudgetState
from o3bench.bench.cell import Cell, _load_checkpoint, build_algorithm, cell_dataset
from o3bench.bench.evaluate import eval_seed


def load_trained(record: dict, checkpoint_dir: str | Path):
    """The trained algorithm of a stored cell, from its final checkpoint."""
    if record.get("status") != "ok":
        raise ValueError(f"cell {record.get('label') or record['algorithm']}/{record['task']} did not finish: "
                         f"{record.get('failure')}")
    c = record["cell"]
    # The options the record trained with, all of them (its resolved config), so that a default
    # changed since does not rebuild other networks; the cell's own overrides where the record's
    # config names an option this o3bench no longer has.
    options = c["config"]
    stored = record.get("config")
    if isinstance(stored, dict) and set(stored) <= {f.name for f in dataclasses.fields(algorithms.get(c["algorithm"]).Config)}:
        options = stored
    cell = Cell(c["algorithm"], c["task"], c["cost_limit"], c["seed"], options, c["episodes"], c["dataset"],
                c["dataset_seed"], c.get("suite"), c["checkpoint_every"], c.get("variant"),
                c.get("dataset_filters") or {}, precision=c.get("precision", "float32"))
    if record.get("config_hash") not in (None, cell.config_hash):
        warnings.warn(f"{cell.algorithm} on {cell.task}: the record was trained under config {record['config_hash']}; "
                      f"with its options this o3bench resolves {cell.config_hash} (an option added or removed since "
                      "takes today's default): the replay loads the record's checkpoint into these networks",
                      stacklevel=2)
    algo, _ = build_algorithm(cell, cell_dataset(cell))  # as the cell built it, on the same data
    # The file the record was evaluated from (records name it); older records: the cell's name for it.
    path = Path(checkpoint_dir) / ((record.get("checkpoint") or {}).get("file") or cell.checkpoint_name())
    state = _load_checkpoint(path, log=lambda m: None)
    if state is None or not state.get("final"):
        raise FileNotFoundError(f"no final checkpoint {path.name} in {checkpoint_dir}; rerun the cell")
    algo.load_state_dict(state["algorithm"])
    return algo, cell


def record_video(algo, cell: Cell, path: str | Path, episodes: int = 1, fps: int | None = None) -> dict:
    """Run ``episodes`` evaluation episodes (the cell's own first eval seeds) and write them as a GIF."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import animation
    from matplotlib import pyplot as plt

    spec = tasks.get(cell.task)
    env = tasks.make(spec.id, render_mode="rgb_array")
    frames, returns, costs = [], [], []
    for ep in range(episodes):
        seed = eval_seed(cell.seed, ep)
        algo.begin_episode(seed)
        obs, _ = env.reset(seed=seed)
        budget = BudgetState(0, 0.0, float(cell.cost_limit), spec.episode_len)
        done, ret, cost = False, 0.0, 0.0
        frames.append(env.render())
        while not done:
            action = spec.env_action(algo.act(obs, budget), env.action_space.low, env.action_space.high)
            obs, r, term, trunc, info = env.step(action)
            ret, cost = ret + float(r), cost + float(info["cost"])
            budget.step, budget.cost_so_far = budget.step + 1, cost
            frames.append(env.render())
            done = term or trunc
        returns.append(ret)
        costs.append(cost)
    fps = fps or env.metadata.get("render_fps", 30)
    env.close()
    fig = plt.figure(figsize=(frames[0].shape[1] / 100, frames[0].shape[0] / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.axis("off")
    image = ax.imshow(frames[0])

    def draw(i):
        image.set_data(frames[i])
        return (image,)

    anim = animation.FuncAnimation(fig, draw, frames=len(frames), blit=True)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=animation.PillowWriter(fps=fps))
    plt.close(fig)
    return {"path": str(path), "frames": len(frames), "returns": returns, "costs": costs}
