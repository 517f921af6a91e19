"""Gradient steps per second of o3bench's BCQ-Lag against OSRL's own ``BCQL``/``BCQLTrainer``,
side by side in one process at the same shapes (obs 34, act 8, batch 512, OSRL's defaults from
``examples/configs/bcql_configs.py``), one torch thread, float32.

    python -m o3bench.bench.perf.bcq_lag [--blocks 6] [--block-steps 10] [--osrl-site DIR]
    python -m o3bench.bench.perf.bcq_lag --parity [--cost-limit 0]   # same weights and noise: same losses?

The two run in alternating blocks of ``--block-steps`` steps, so load from other processes hits
both alike; the rate of each is its steps over its summed block time (wall clock), with the median
block rate and the steps per CPU-second of the process beside it (on a shared machine the last is
the steadier figure). OSRL comes from ``osrl-lib`` 0.1.0 installed beside the project, e.g.

    pip install --target /work/osrl-site osrl-lib==0.1.0 --no-deps

(``--osrl-site`` or ``$OSRL_SITE``, default /work/osrl-site). Only ``osrl/common/net.py`` and
``osrl/algorithms/bcql.py`` are loaded; what they import and the timing does not need (FSRL's
loggers, and gymnasium if absent) is stubbed. Without osrl-lib the o3bench side runs alone and
the script says so.
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time
import types
from pathlib import Path

import torch

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.bench.perf.common import random_data

OBS_DIM, ACT_DIM, BATCH, EPISODE_LEN, COST_LIMIT = 34, 8, 512, 200, 10.0



def load_osrl(site: str):
    """OSRL's BCQL and BCQLTrainer from an osrl-lib install at ``site``, or None if there is none."""
    root = Path(site) / "osrl"
    if not (root / "algorithms" / "bcql.py").exists():
        return None
    if site not in sys.path:
        sys.path.insert(0, site)
    # Empty packages, so that importing osrl.common.net does not run osrl/common/__init__.py
    # (which pulls in its dataset and experiment utilities: scipy, yaml, wandb).
    for name, path in (("osrl", root), ("osrl.common", root / "common"), ("osrl.algorithms", root / "algorithms")):
        pkg = types.ModuleType(name)
        pkg.__path__ = [str(path)]
        sys.modules[name] = pkg

    class _Logger:  # FSRL's loggers: only .store is called inside train_one_step
        def __init__(self, *args, **kwargs) -> None:
            pass

        def store(self, **kwargs) -> None:
            pass

    fsrl, fsrl_utils = types.ModuleType("fsrl"), types.ModuleType("fsrl.utils")
    fsrl_utils.DummyLogger = fsrl_utils.WandbLogger = _Logger
    fsrl.utils = fsrl_utils
    sys.modules.setdefault("fsrl", fsrl)
    sys.modules.setdefault("fsrl.utils", fsrl_utils)
    try:
        importlib.import_module("gymnasium")
    except ImportError:
        gym = types.ModuleType("gymnasium")
        gym.Env = object
        sys.modules["gymnasium"] = gym
    bcql = importlib.import_module("osrl.algorithms.bcql")
    return bcql.BCQL, bcql.BCQLTrainer


def make_o3bench():
    cls = algorithms.get("bcq_lag")
    algo = cls(make_config(cls.Config, {"batch_size": BATCH}), TaskContext("perf", OBS_DIM, ACT_DIM, EPISODE_LEN,
                                                                           COST_LIMIT), 0)
    data = algo.prepare(random_data())
    gen = torch.Generator().manual_seed(1)
    batches = [data.sample(BATCH, gen) for _ in range(8)]

    def step(i: int) -> None:
        algo.update(batches[i % len(batches)])

    return step


def make_osrl(BCQL, BCQLTrainer):
    torch.manual_seed(0)
    # OSRL's BCQLTrainConfig defaults (examples/configs/bcql_configs.py).
    model = BCQL(state_dim=OBS_DIM, action_dim=ACT_DIM, max_action=1.0, a_hidden_sizes=[256, 256],
                 c_hidden_sizes=[256, 256], vae_hidden_sizes=400, sample_action_num=10, gamma=0.99, tau=0.005,
                 phi=0.05, lmbda=0.75, beta=0.5, PID=[0.1, 0.003, 0.001], num_q=2, num_qc=2,
                 cost_limit=int(COST_LIMIT), episode_len=EPISODE_LEN, device="cpu")
    trainer = BCQLTrainer(model, env=None, actor_lr=1e-3, critic_lr=1e-3, vae_lr=1e-3, reward_scale=0.1,
                          cost_scale=1.0, device="cpu")
    data = random_data()
    gen = torch.Generator().manual_seed(1)
    batches = []
    for _ in range(8):
        b = data.sample(BATCH, gen)
        done = torch.maximum(b.terminals, b.timeouts)  # OSRL: done = terminals | timeouts
        batches.append((b.obs, b.next_obs, b.actions, 0.1 * b.rewards, b.costs, done))

    def step(i: int) -> None:
        trainer.train_one_step(*batches[i % len(batches)])

    return step


class _Tape:
    """Stands in for ``torch`` inside a module: ``randn``/``randn_like`` hand out prepared normals in
    order (so both implementations see the same noise), everything else is torch itself."""

    def __init__(self, draws: list[torch.Tensor]) -> None:
        self.draws = list(draws)

    def __getattr__(self, name):
        return getattr(torch, name)

    def _next(self, shape) -> torch.Tensor:
        x = self.draws.pop(0)
        if tuple(x.shape) != tuple(shape):
            raise AssertionError(f"noise of shape {tuple(shape)} asked for, {tuple(x.shape)} prepared")
        return x.clone()

    def randn(self, *shape, generator=None, **kwargs):
        return self._next(shape[0] if len(shape) == 1 and isinstance(shape[0], (tuple, list, torch.Size)) else shape)

    def randn_like(self, t, **kwargs):
        return self._next(t.shape)


def check_parity(steps: int = 8, osrl_site: str | None = None, batch: int = 256, cost_limit: float = 0.0) -> list[dict]:
    """o3bench's BCQ-Lag with OSRL's switches (``time_limits = "terminal"``, ``osrl_cost_backup``)
    against OSRL's BCQL from the same weights and the same noise (OSRL's cost target replays the
    reward target's candidates, which is what o3bench shares): per step, both sides' losses. A cost
    limit of 0 makes every cost estimate a violation, so the PID multiplier and penalty take part."""
    import o3bench.algorithms.core.vae as o3_vae
    from o3bench.algorithms import bcq_lag

    torch.set_num_threads(1)
    osrl = load_osrl(osrl_site or os.environ.get("OSRL_SITE", "/work/osrl-site"))
    if osrl is None:
        raise SystemExit("osrl-lib is not importable (see the module docstring)")
    BCQL, BCQLTrainer = osrl
    osrl_net = sys.modules["osrl.common.net"]
    stats: dict[str, float] = {}

    class Capture:
        def store(self, **kw):
            stats.update({k: float(v) for k, v in kw.items()})

    torch.manual_seed(0)
    model = BCQL(state_dim=OBS_DIM, action_dim=ACT_DIM, max_action=1.0, a_hidden_sizes=[256, 256],
                 c_hidden_sizes=[256, 256], vae_hidden_sizes=400, sample_action_num=10, gamma=0.99, tau=0.005,
                 phi=0.05, lmbda=0.75, beta=0.5, PID=[0.1, 0.003, 0.001], num_q=2, num_qc=2,
                 cost_limit=cost_limit, episode_len=EPISODE_LEN, device="cpu")
    trainer = BCQLTrainer(model, env=None, logger=Capture(), actor_lr=1e-3, critic_lr=1e-3, vae_lr=1e-3)
    cls = algorithms.get("bcq_lag")
    algo = cls(make_config(cls.Config, {"batch_size": batch, "time_limits": "terminal", "osrl_cost_backup": True}),
               TaskContext("parity", OBS_DIM, ACT_DIM, EPISODE_LEN, cost_limit), 0)
    data = algo.prepare(random_data())
    with torch.no_grad():  # the same weights on both sides
        v, ov = algo.vae, model.vae
        for mine, theirs in zip([v.encoder[0], v.encoder[2], v.mean, v.log_std, v.decoder[0], v.decoder[2], v.decoder[4]],
                                [ov.e1, ov.e2, ov.mean, ov.log_std, ov.d1, ov.d2, ov.d3]):
            mine.load_state_dict(theirs.state_dict())
        for mine, theirs in zip([m for m in algo.actor.net if isinstance(m, torch.nn.Linear)],
                                [m for m in model.actor.pi if isinstance(m, torch.nn.Linear)]):
            mine.load_state_dict(theirs.state_dict())
        heads = [*model.critic.q1_nets, *model.critic.q2_nets, *model.cost_critic.q1_nets, *model.cost_critic.q2_nets]
        algo.critic.load_from_mlps(heads)
        algo.actor_target.load_state_dict(algo.actor.state_dict())
        algo.critic_target.load_state_dict(algo.critic.state_dict())
    latent, n = algo.vae.latent_dim, algo.config.num_samples
    gen = torch.Generator().manual_seed(1)
    rows = []
    for step in range(steps):
        b = data.sample(batch, gen)
        eps, zc, za = (torch.randn(batch, latent, generator=gen), torch.randn(batch * n, latent, generator=gen),
                       torch.randn(batch, latent, generator=gen))
        chunks = list(zc.split(bcq_lag.TARGET_CHUNK * n))
        osrl_net.torch, o3_vae.torch = _Tape([eps, zc, zc, za]), _Tape([eps, *chunks, za])
        try:
            done = torch.maximum(b.terminals, b.timeouts)
            trainer.train_one_step(b.obs, b.next_obs, b.actions, 0.1 * b.rewards, b.costs, done)
            mine = algo.update(b)
        finally:
            osrl_net.torch = o3_vae.torch = torch
        rows.append({"step": step, **{k: (mine[k], stats[o]) for k, o in (
            ("vae_loss", "loss/loss_vae"), ("reward_critic_loss", "loss/critic_loss"),
            ("cost_critic_loss", "loss/cost_critic_loss"), ("actor_loss", "loss/actor_loss"),
            ("multiplier", "loss/lagrangian"))}})
    return rows


def measure(blocks: int = 6, block_steps: int = 10, osrl_site: str | None = None) -> dict:
    torch.set_num_threads(1)
    site = osrl_site or os.environ.get("OSRL_SITE", "/work/osrl-site")
    runners = {"o3bench": make_o3bench()}
    osrl = load_osrl(site)
    if osrl is not None:
        runners["osrl"] = make_osrl(*osrl)
    for step in runners.values():  # warm-up: first-call allocations and kernel selection
        for i in range(2):
            step(i)
    times: dict[str, list[float]] = {k: [] for k in runners}
    cpu: dict[str, float] = {k: 0.0 for k in runners}
    for b in range(blocks):
        for name, step in runners.items():
            t0, c0 = time.perf_counter(), time.process_time()
            for i in range(block_steps):
                step(b * block_steps + i)
            times[name].append(time.perf_counter() - t0)
            cpu[name] += time.process_time() - c0
    out = {name: {"steps_per_s": blocks * block_steps / sum(ts),
                  "median_block_steps_per_s": statistics.median(block_steps / t for t in ts),
                  "steps_per_cpu_s": blocks * block_steps / cpu[name]}
           for name, ts in times.items()}
    out["osrl_available"] = osrl is not None
    if osrl is not None:
        out["ratio"] = out["o3bench"]["steps_per_s"] / out["osrl"]["steps_per_s"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--blocks", type=int, default=6)
    p.add_argument("--block-steps", type=int, default=10)
    p.add_argument("--osrl-site", default=None, help="directory holding an osrl-lib 0.1.0 install")
    p.add_argument("--cost-limit", type=float, default=0.0, help="the cost limit of --parity")
    p.add_argument("--parity", action="store_true",
                   help="instead of timing: compare losses with OSRL's from the same weights and noise")
    a = p.parse_args(argv)
    if a.parity:
        worst = 0.0
        for row in check_parity(osrl_site=a.osrl_site, cost_limit=a.cost_limit):
            cells = []
            for k, pair in row.items():
                if k == "step":
                    continue
                mine, theirs = pair
                rel = abs(mine - theirs) / max(abs(theirs), 1e-8)
                worst = max(worst, rel if abs(theirs) > 1e-6 else abs(mine - theirs))
                cells.append(f"{k} {mine:.6g} / {theirs:.6g}")
            print(f"step {row['step']}: " + ", ".join(cells))
        print(f"largest relative difference o3bench / OSRL: {worst:.2e}")
        return 0
    res = measure(a.blocks, a.block_steps, a.osrl_site)
    print(f"BCQ-Lag step, obs {OBS_DIM}, act {ACT_DIM}, batch {BATCH}, float32, 1 torch thread, "
          f"{a.blocks} alternating blocks of {a.block_steps} steps")
    for name in ("o3bench", "osrl"):
        if name in res:
            r = res[name]
            print(f"  {name:8s} {r['steps_per_s']:7.2f} steps/s (median block {r['median_block_steps_per_s']:.2f}; "
                  f"{r['steps_per_cpu_s']:.2f} per CPU-second)")
    if res["osrl_available"]:
        print(f"  ratio o3bench / osrl: {res['ratio']:.2f}x")
    else:
        print("  osrl-lib is not importable (see the module docstring): o3bench's side only")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
