"""The dataset card's figure: every trajectory's (cost return, reward return), as DSRL users know it."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from o3bench.tasks.datasets.schema import Dataset  # noqa: E402


def scatter_png(ds: Dataset, path: str | Path, title: str, cost_limits: tuple[float, ...] = (),
                reward_range: tuple[float, float] | None = None) -> Path:
    rets, costs = ds.episode_returns_costs()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.scatter(costs, rets, s=6, alpha=0.6)
    for k in cost_limits:
        ax.axvline(k, color="red", linestyle="--", linewidth=0.8)
        ax.annotate(f"κ={k:g}", (k, ax.get_ylim()[1]), fontsize=7, color="red", ha="left", va="top")
    if reward_range is not None:
        for r in reward_range:
            ax.axhline(r, color="grey", linestyle=":", linewidth=0.8)
    ax.set_xlabel("episode cost")
    ax.set_ylabel("episode return")
    ax.set_title(f"{title}: {len(rets)} trajectories, {len(ds)} transitions", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
