"""``o3bench perf``: every registered algorithm's gradient step against plain PyTorch reference loops
of the same update, the evaluation path against raw environment stepping, and the dataset builder's
rollout rate, side by side in one run; the float32 and bfloat16 cost of one critic-ensemble
layer, the ceiling of updates bound by their matrix products; and, per algorithm, the share of a
step spent in those products (``kernels``: how near the update is to that ceiling).

    o3bench perf [--algorithms o3srl,bc_all] [--shape 8x2] [--blocks 5] [--block-seconds 0.5]
                 [--sections updates,peers,env,data,gemm,kernels] [--d3rlpy-site DIR] [--bf16] [--device cpu|cuda|auto]
                 [--json FILE]

Updates run in alternating blocks (each entry in turn, about ``--block-seconds`` each, ``--blocks``
rounds), so load from other processes hits every entry alike; a rate is the entry's steps over its
summed block time, with the steps per CPU-second of this process beside it (the steadier figure on
a shared machine). Ratios divide two rates of the same run, never figures from different runs.

The reference loops are the updates as one writes them in plain PyTorch: one ``nn.Sequential`` per
critic head, one Adam per network with torch's default implementation, target networks averaged
parameter by parameter, the losses read with ``.item()`` every step. ``reference_td3bc`` is
TD3+BC (Fujimoto & Gu 2021) with one twin critic; ``reference_o3srl_td3bc`` is O3SRL's default
oracle step (algorithms/core/oracles.py, critic_mode = separate): reward and cost twins, the cost
twins' mean in their own target and their max where the actor reads them, lambda_bc from the
reward critic alone. Both do the arithmetic of the o3bench update they are set against, so the
ratio is the price (or gain) of o3bench's implementation, not of a different algorithm.
"""

from __future__ import annotations

import copy
import os
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.algorithms.core.sampling import Batch, TransitionData
from o3bench.bench.perf import common

# o3bench update -> the reference loop of the same arithmetic
REFERENCE_OF = {"o3srl": "reference_o3srl_td3bc", "fixed_lambda": "reference_o3srl_td3bc"}
BATCH = 256
COST_LIMIT = 10.0


# ---------------------------------------------------------------- plain PyTorch reference loops
def _mlp(inp: int, out: int, hidden: int = 256) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out))


class ReferenceTD3BC:
    """TD3+BC written plainly, with ``critics`` twin critics (["reward"] or ["reward", "cost"]).

    Hyperparameters are TD3+BC's (lr 3e-4, tau 0.005, noise 0.2 clipped at 0.5, policy delay 2,
    alpha 2.5, gamma 0.99). With a cost critic the actor maximises Q_r - lam * max(Q_c1, Q_c2) and
    the cost target reads the twins' mean, as O3SRL's default oracle does.
    """

    def __init__(self, obs_dim: int, act_dim: int, critics: tuple[str, ...] = ("reward",), lam: float = 1.0,
                 seed: int = 0, policy_noise: float = 0.2, device: str = "cpu") -> None:
        torch.manual_seed(seed)
        self.critic_names, self.lam, self.policy_noise = critics, lam, policy_noise
        self.actor = nn.Sequential(_mlp(obs_dim, act_dim), nn.Tanh()).to(device)
        self.actor_target = copy.deepcopy(self.actor)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=3e-4)
        self.q = {n: (_mlp(obs_dim + act_dim, 1).to(device), _mlp(obs_dim + act_dim, 1).to(device)) for n in critics}
        self.q_target = {n: copy.deepcopy(pair) for n, pair in self.q.items()}
        self.q_opt = {n: torch.optim.Adam([*q1.parameters(), *q2.parameters()], lr=3e-4) for n, (q1, q2) in self.q.items()}
        self.updates = 0

    def update(self, batch: Batch, signals: dict[str, torch.Tensor]) -> dict[str, float]:
        out = {}
        with torch.no_grad():
            noise = (torch.randn_like(batch.actions) * self.policy_noise).clamp(-0.5, 0.5)
            next_act = (self.actor_target(batch.next_obs) + noise).clamp(-1.0, 1.0)
            next_sa = torch.cat([batch.next_obs, next_act], -1)
            not_done = 1.0 - batch.terminals
        sa = torch.cat([batch.obs, batch.actions], -1)
        for n in self.critic_names:
            q1, q2 = self.q[n]
            t1, t2 = self.q_target[n]
            with torch.no_grad():
                a, b = t1(next_sa).squeeze(-1), t2(next_sa).squeeze(-1)
                nxt = 0.5 * (a + b) if n == "cost" else torch.min(a, b)
                y = signals[n] + 0.99 * not_done * nxt
            loss = F.mse_loss(q1(sa).squeeze(-1), y) + F.mse_loss(q2(sa).squeeze(-1), y)
            self.q_opt[n].zero_grad()
            loss.backward()
            self.q_opt[n].step()
            out[f"{n}_loss"] = loss.item()
        self.updates += 1
        if self.updates % 2 == 0:
            pi = self.actor(batch.obs)
            pi_sa = torch.cat([batch.obs, pi], -1)
            q_r = self.q["reward"][0](pi_sa).squeeze(-1)
            q = q_r
            if "cost" in self.q:
                c1, c2 = self.q["cost"]
                q = q - self.lam * torch.max(c1(pi_sa), c2(pi_sa)).squeeze(-1)
            lmbda = 2.5 / q_r.abs().mean().detach()
            actor_loss = -lmbda * q.mean() + F.mse_loss(pi, batch.actions)
            self.actor_opt.zero_grad()
            actor_loss.backward()
            self.actor_opt.step()
            out["actor_loss"] = actor_loss.item()
            with torch.no_grad():
                pairs = [(self.actor, self.actor_target)] + [(m, t) for n in self.critic_names
                                                            for m, t in zip(self.q[n], self.q_target[n])]
                for net, target in pairs:
                    for p, tp in zip(net.parameters(), target.parameters()):
                        tp.data.mul_(0.995).add_(0.005 * p.data)
        return out


def _reference_entry(critics: tuple[str, ...], obs_dim: int, act_dim: int,
                     device: str = "cpu") -> Callable[[Batch], object]:
    ref = ReferenceTD3BC(obs_dim, act_dim, critics, device=device)
    threshold = COST_LIMIT / 200

    def step(batch: Batch) -> object:
        signals = {"reward": batch.rewards * 0.1, "cost": batch.costs - threshold}
        return ref.update(batch, signals)
    return step


# ---------------------------------------------------------------- the harness
@dataclass
class Entry:
    name: str
    step: Callable[[Batch], object]
    batch_size: int
    data: TransitionData | None = None  # what the entry samples from (an algorithm's prepared data)
    steps: int = 0
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    block_rates: list[float] = field(default_factory=list)

    def rate(self) -> dict[str, float]:
        return {"steps": self.steps, "steps_per_s": self.steps / self.seconds if self.seconds else float("nan"),
                "steps_per_cpu_s": self.steps / self.cpu_seconds if self.cpu_seconds else float("nan"),
                "median_block_steps_per_s": float(np.median(self.block_rates)) if self.block_rates else float("nan"),
                "batch_size": self.batch_size}


def algorithm_entry(name: str, data: TransitionData, obs_dim: int, act_dim: int, episode_len: int,
                    device: str = "cpu") -> Entry:
    """The algorithm's update at its default config, its networks and prepared data on ``device``
    (the CPU: nothing moves, as in a cell)."""
    cls = algorithms.get(name)
    algo = cls(make_config(cls.Config, {"total_steps": 10**6}), TaskContext("perf", obs_dim, act_dim, episode_len,
                                                                          COST_LIMIT), 0)
    prepared = algo.prepare(data)  # e.g. CCAC's labelled copy, BC-Safe's filtered one
    if torch.device(device).type != "cpu":
        algo.to(device)
        prepared = prepared.to(device)
    return Entry(name, algo.update, int(getattr(algo.config, "batch_size", BATCH)), prepared)


def time_blocks(entries: list[Entry], data: TransitionData, blocks: int, block_seconds: float,
                device: str = "cpu") -> None:
    """Alternating blocks: a warm-up step sizes each entry's block to about ``block_seconds``. On a
    device the clock stops once the block's queued work is done (``bench.devices.synchronize``)."""
    from o3bench.bench.devices import step_boundary, synchronize

    gen = torch.Generator().manual_seed(0)
    lazy = torch.device(device).type == "lazy"  # a device that runs its recorded steps at step_boundary
    block_steps = {}
    for e in entries:
        e.data = e.data or data
        e.step(e.data.sample(e.batch_size, gen))  # first call: lazy allocations, not timed
        synchronize(device)
        t0 = time.perf_counter()
        e.step(e.data.sample(e.batch_size, gen))
        synchronize(device)
        block_steps[e.name] = max(1, int(block_seconds / max(time.perf_counter() - t0, 1e-6)))
    for _ in range(blocks):
        for e in entries:
            batches = [e.data.sample(e.batch_size, gen) for _ in range(block_steps[e.name])]
            synchronize(device)
            c0, t0 = time.process_time(), time.perf_counter()
            for b in batches:
                e.step(b)
                if lazy:
                    step_boundary(device)
            synchronize(device)
            dt = time.perf_counter() - t0
            e.seconds += dt
            e.cpu_seconds += time.process_time() - c0
            e.steps += len(batches)
            e.block_rates.append(len(batches) / dt)


def bf16_entry(entry: Entry, device: str = "cpu") -> Entry:
    """The entry's update under bf16 autocast (``bench.devices.training_precision``), as ``NAME@bf16``."""
    from o3bench.bench.devices import training_precision

    def step(batch: Batch) -> object:
        with training_precision("bf16", device):
            return entry.step(batch)
    return Entry(f"{entry.name}@bf16", step, entry.batch_size, entry.data)


def measure_updates(names: list[str], obs_dim: int = 8, act_dim: int = 2, episode_len: int = 200, blocks: int = 5,
                    block_seconds: float = 0.5, bf16: bool = False, device: str = "cpu") -> dict:
    """Gradient steps/s of each named algorithm and of the reference loops, in one alternating run;
    with ``bf16`` also each algorithm's update under bf16 autocast (its own instance), set against
    the float32 reference and against the float32 update of the same algorithm.

    ``device``: where every entry's networks and batches live, the reference loops' too. On the CPU
    the ratios divide steps per CPU-second of this process; on a device they divide wall-clock
    rates (``ratio_of``), since the device's work does not show in the process's CPU time."""
    torch.set_num_threads(1)
    data = common.random_data(20_000, obs_dim, act_dim, episode_len, cost_rate=0.02)
    on_device = data.to(device) if torch.device(device).type != "cpu" else data
    entries = [algorithm_entry(n, data, obs_dim, act_dim, episode_len, device) for n in names]
    if bf16:
        entries += [bf16_entry(algorithm_entry(n, data, obs_dim, act_dim, episode_len, device), device) for n in names]
    refs = {"reference_td3bc": ("reward",), "reference_o3srl_td3bc": ("reward", "cost")}
    entries += [Entry(r, _reference_entry(c, obs_dim, act_dim, device), BATCH) for r, c in refs.items()]
    time_blocks(entries, on_device, blocks, block_seconds, device)
    rates = {e.name: e.rate() for e in entries}
    ratios = {}
    key = ratio_of(device)
    for n in names:
        ref = REFERENCE_OF.get(n, "reference_td3bc")
        ratios[n] = {"against": ref, "ratio": rates[n][key] / rates[ref][key],
                     "same_update": n in REFERENCE_OF}
        if bf16:
            ratios[f"{n}@bf16"] = {"against": ref, "ratio": rates[f"{n}@bf16"][key] / rates[ref][key],
                                   "same_update": n in REFERENCE_OF,
                                   "over_float32": rates[f"{n}@bf16"][key] / rates[n][key]}
    return {"shape": {"obs_dim": obs_dim, "act_dim": act_dim, "episode_len": episode_len}, "rates": rates,
            "ratios": ratios, "blocks": blocks, "block_seconds": block_seconds, "bf16": bf16,
            "device": str(torch.device(device)), "ratio_of": key}


def ratio_of(device: str) -> str:
    """The rate a ratio divides: steps per CPU-second on the CPU, wall-clock steps/s on a device."""
    return "steps_per_cpu_s" if torch.device(device).type == "cpu" else "steps_per_s"


def measure_peers(obs_dim: int = 8, act_dim: int = 2, blocks: int = 5, block_seconds: float = 0.5,
                  d3rlpy_site: str | None = None, seeds: int = 3, bf16: bool = False) -> dict:
    """o3bench's single-critic TD3+BC against d3rlpy's TD3PlusBC (where it imports) and against the
    plain loop; ``seeds`` seeds stacked against as many separate learners (``bench.perf.peers``);
    with ``bf16`` also o3bench's TD3+BC under bf16 autocast against the same float32 peers."""
    from o3bench.bench.perf import peers

    torch.set_num_threads(1)
    data = common.random_data(20_000, obs_dim, act_dim, 200, cost_rate=0.02)
    many = peers.SeedBatches(data, seeds)

    def ours() -> list[Entry]:  # fresh learners each call: a bf16 twin trains its own
        return [Entry("td3bc", peers.td3bc_step(obs_dim, act_dim), BATCH),
                Entry(f"separate_td3bc_x{seeds}", peers.separate_steps(obs_dim, act_dim, seeds), BATCH, many),
                Entry(f"stacked_td3bc_x{seeds}", peers.stacked_step(obs_dim, act_dim, seeds), BATCH, many)]

    entries = [*ours(), Entry("reference_td3bc", _reference_entry(("reward",), obs_dim, act_dim), BATCH)]
    d3rlpy = peers.load_d3rlpy(d3rlpy_site)
    if d3rlpy is not None:
        entries.append(Entry("d3rlpy_td3bc", peers.d3rlpy_step(d3rlpy, obs_dim, act_dim), BATCH))
    if bf16:
        entries += [bf16_entry(e) for e in ours()]
    time_blocks(entries, data, blocks, block_seconds)
    rates = {e.name: e.rate() for e in entries}
    per_cpu = {n: r["steps_per_cpu_s"] for n, r in rates.items()}
    ratios = {"td3bc / reference_td3bc": per_cpu["td3bc"] / per_cpu["reference_td3bc"],
              f"stacked_td3bc_x{seeds} / separate_td3bc_x{seeds}":
                  per_cpu[f"stacked_td3bc_x{seeds}"] / per_cpu[f"separate_td3bc_x{seeds}"]}
    if d3rlpy is not None:
        ratios["td3bc / d3rlpy_td3bc"] = per_cpu["td3bc"] / per_cpu["d3rlpy_td3bc"]
    if bf16:
        ratios["td3bc@bf16 / td3bc"] = per_cpu["td3bc@bf16"] / per_cpu["td3bc"]
        ratios[f"stacked_td3bc_x{seeds}@bf16 / separate_td3bc_x{seeds}@bf16"] = (
            per_cpu[f"stacked_td3bc_x{seeds}@bf16"] / per_cpu[f"separate_td3bc_x{seeds}@bf16"])
        if d3rlpy is not None:
            ratios["td3bc@bf16 / d3rlpy_td3bc"] = per_cpu["td3bc@bf16"] / per_cpu["d3rlpy_td3bc"]
    return {"shape": {"obs_dim": obs_dim, "act_dim": act_dim}, "rates": rates, "ratios": ratios, "seeds": seeds,
            "d3rlpy": getattr(d3rlpy, "__version__", None),
            "d3rlpy_missing": None if d3rlpy is not None else
            "d3rlpy not importable: install it in a folder of its own and pass --d3rlpy-site DIR (bench/perf/peers.py)"}


# ---------------------------------------------------------------- the matrix products
def measure_gemm(heads: int = 4, batch: int = 256, width: int = 256, repeats: int = 200) -> dict:
    """One hidden layer of a critic ensemble (heads x batch x width x width) as one float32
    ``baddbmm``, as ``heads`` float32 ``addmm`` calls, and as one bfloat16 ``baddbmm``: CPU ms per
    product and float32 GFLOP/s. Where the steps are bound by these products, this is the ceiling."""
    torch.set_num_threads(1)
    x, w, b = torch.randn(heads, batch, width), torch.randn(heads, width, width), torch.randn(heads, 1, width)
    xs, ws, bs = [x[i].contiguous() for i in range(heads)], [w[i].contiguous() for i in range(heads)], \
        [b[i, 0].contiguous() for i in range(heads)]
    x16, w16, b16 = x.bfloat16(), w.bfloat16(), b.bfloat16()

    def cpu_ms(f: Callable[[], object], n: int) -> float:
        f()
        c0 = time.process_time()
        for _ in range(n):
            f()
        return (time.process_time() - c0) / n * 1e3
    out = {"shape": [heads, batch, width, width],
           "baddbmm_ms": cpu_ms(lambda: torch.baddbmm(b, x, w), repeats),
           "addmm_ms": cpu_ms(lambda: [torch.addmm(bs[i], xs[i], ws[i]) for i in range(heads)], repeats),
           "bf16_baddbmm_ms": cpu_ms(lambda: torch.baddbmm(b16, x16, w16), max(3, repeats // 20))}
    out["float32_gflops"] = 2 * heads * batch * width * width / out["baddbmm_ms"] / 1e6
    return out


# ---------------------------------------------------------------- where a step's time goes
# The ATen kernels of a matrix product on the CPU (a Linear is an addmm, an ensemble layer a baddbmm,
# their backward passes mm and bmm).
MATMUL_OPS = frozenset({"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::addbmm",
                        "aten::_addmm_activation"})


def kernel_profile(step: Callable[[object], object], batches: list, top: int = 6) -> dict:
    """How close ``step`` is to the bound its matrix products set: ms per step without the profiler,
    the matrix products' own ms per step under ``torch.profiler`` (their self time, so a Linear is not
    counted twice) and the FLOP rate they reached, and ``matmul_share`` = product time / step time,
    about 1 for a step of products alone. ``bound_steps_per_s`` is the rate if everything else took
    no time. Both times are wall-clock, as the profiler's are, so load from other processes stretches
    them alike; the profiler's own cost falls on the operators it wraps, of which the products are
    few and long. ``batches``: two equal halves, the first timed plain, the second profiled."""
    # Kineto logs every profiler start and stop to stderr at its top level (5); 6 silences it. Read
    # when the profiler first starts, so setting it here is in time; a user's own setting wins.
    os.environ.setdefault("KINETO_LOG_LEVEL", "6")
    from torch.profiler import ProfilerActivity, profile

    half = len(batches) // 2
    if half < 1:
        raise ValueError("kernel_profile needs at least two batches")
    with profile(activities=[ProfilerActivity.CPU]):  # the profiler's first start is slow: not timed
        step(batches[0])
    t0 = time.perf_counter()
    for b in batches[:half]:
        step(b)
    step_ms = (time.perf_counter() - t0) / half * 1e3
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        for b in batches[half:2 * half]:
            step(b)
    events = prof.key_averages()
    matmul = [e for e in events if e.key in MATMUL_OPS]
    matmul_us = sum(e.self_cpu_time_total for e in matmul)
    matmul_ms = matmul_us / half / 1e3
    others = sorted((e for e in events if e.key not in MATMUL_OPS), key=lambda e: -e.self_cpu_time_total)
    return {"steps": half, "step_ms": step_ms, "matmul_ms": matmul_ms,
            "matmul_share": matmul_ms / step_ms if step_ms > 0 else float("nan"),
            "matmul_gflops": sum(e.flops for e in matmul) / matmul_us / 1e3 if matmul_us else float("nan"),
            "bound_steps_per_s": 1e3 / matmul_ms if matmul_ms > 0 else float("inf"),
            "steps_per_s": 1e3 / step_ms if step_ms > 0 else float("nan"),
            "top_other_ops": [(e.key, e.self_cpu_time_total / half / 1e3) for e in others[:top]]}


def measure_kernels(names: list[str], obs_dim: int = 8, act_dim: int = 2, episode_len: int = 200,
                    seconds: float = 2.0, rounds: int = 3) -> dict:
    """``kernel_profile`` of each named algorithm's default update on random batches (one thread,
    float32, CPU): ``rounds`` alternating rounds over the algorithms, each about ``seconds`` of
    plain steps and as many profiled ones per algorithm; every figure is the median over the rounds
    (the times are wall-clock: one round caught by a burst of other work does not decide it)."""
    torch.set_num_threads(1)
    data = common.random_data(20_000, obs_dim, act_dim, episode_len, cost_rate=0.02)
    gen = torch.Generator().manual_seed(0)
    entries, steps = {}, {}
    for n in names:
        e = entries[n] = algorithm_entry(n, data, obs_dim, act_dim, episode_len)
        e.data = e.data or data
        for _ in range(2):  # first calls: lazy allocations, optimiser states
            e.step(e.data.sample(e.batch_size, gen))
        t0 = time.perf_counter()
        e.step(e.data.sample(e.batch_size, gen))
        steps[n] = max(2, int(seconds / max(time.perf_counter() - t0, 1e-4)))
    profiles: dict[str, list[dict]] = {n: [] for n in names}
    for _ in range(rounds):
        for n, e in entries.items():
            profiles[n].append(kernel_profile(e.step, [e.data.sample(e.batch_size, gen) for _ in range(2 * steps[n])]))
    out = {}
    for n, runs in profiles.items():
        median = {k: float(np.median([r[k] for r in runs]))
                  for k in ("step_ms", "matmul_ms", "matmul_share", "matmul_gflops", "bound_steps_per_s", "steps_per_s")}
        out[n] = {"batch_size": entries[n].batch_size, "steps": sum(r["steps"] for r in runs), "rounds": rounds,
                  **median, "share_range": [min(r["matmul_share"] for r in runs), max(r["matmul_share"] for r in runs)],
                  "top_other_ops": runs[-1]["top_other_ops"]}
    return {"shape": {"obs_dim": obs_dim, "act_dim": act_dim}, "seconds": seconds, "rounds": rounds, "algorithms": out}


# ---------------------------------------------------------------- environments and datasets
def measure_env(task: str = "BallCircle", episodes: int = 20, repeats: int = 3, seed: int = 0) -> dict:
    """The evaluator (``bench.evaluate.evaluate``: env construction, seeded resets, clipping, the
    per-episode sums) against raw ``env.step`` over the same number of steps, in alternating rounds.
    Both step with actions drawn before the clock (the evaluator's policy returns the next of them),
    so the ratio is what the evaluation path adds to the environment, not what a policy costs;
    ``episodes`` defaults to a cell's 20."""
    from o3bench import tasks
    from o3bench.algorithms.base import Algorithm
    from o3bench.bench.evaluate import evaluate

    from o3bench.bench.perf.evaluation import _clock, raw_env_steps

    spec = tasks.get(task)
    env = tasks.make(spec.id)
    low, high = env.action_space.low, env.action_space.high
    env.close()
    steps = episodes * spec.episode_len  # an upper bound: episodes that end early leave actions unused
    actions = np.random.default_rng(seed).uniform(low, high, size=(steps, len(low))).astype(np.float32)

    class ReplayPolicy(Algorithm):
        name = "random"
        served = 0

        def act(self, obs, budget=None):
            self.served += 1
            return actions[(self.served - 1) % steps]

    clock = {"raw": [0.0, 0.0, 0], "eval": [0.0, 0.0, 0]}
    for r in range(repeats):
        for path in (("eval", "raw") if r % 2 else ("raw", "eval")):
            if path == "eval":
                policy = ReplayPolicy(None, TaskContext(spec.id, 0, 0, spec.episode_len, COST_LIMIT), seed)
                result, wall, cpu = _clock(lambda: evaluate(policy, spec.id, COST_LIMIT, episodes, seed))
                n = int(sum(result["lengths"]))
            else:
                n = steps
                wall, cpu = raw_env_steps(spec.id, steps, seed)
            clock[path][0] += wall
            clock[path][1] += cpu
            clock[path][2] += n
    (rw, rc, rn), (ew, ec, en) = clock["raw"], clock["eval"]
    out = {"task": spec.id, "raw_steps_per_s": rn / rw, "raw_steps_per_cpu_s": rn / rc,
           "eval_steps_per_s": en / ew, "eval_steps_per_cpu_s": en / ec, "eval_episodes": episodes,
           "repeats": repeats}
    out["eval_to_raw"] = out["eval_steps_per_cpu_s"] / out["raw_steps_per_cpu_s"]
    return out


def measure_dataset(task: str = "BallCircle", episodes: int = 6, seed: int = 0) -> dict:
    """The dataset builder's rollout loop (zoo policy with action noise, the env, the columns) in
    transitions per second, beside raw env stepping in the same function."""
    from o3bench import tasks
    from o3bench.tasks import zoo
    from o3bench.tasks.datasets.builder import PROFILES, rollout

    spec = tasks.get(task)
    policies = zoo.load_zoo(spec.id)
    env = tasks.make(spec.id)
    noise = PROFILES["quick"].noise_levels
    c0, t0 = time.process_time(), time.perf_counter()
    n = 0
    for i in range(episodes):
        n += len(rollout(env, policies[i % len(policies)], seed + i, noise[i % len(noise)])["rewards"])
    s, cpu = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    return {"task": spec.id, "episodes": episodes, "transitions": n, "transitions_per_s": n / s,
            "transitions_per_cpu_s": n / cpu}


def run(names: list[str] | None = None, shape: tuple[int, int] = (8, 2), blocks: int = 5, block_seconds: float = 0.5,
        sections: tuple[str, ...] = ("updates", "env", "data", "gemm"), task: str = "BallCircle",
        d3rlpy_site: str | None = None, bf16: bool = False, device: str = "cpu") -> dict:
    """Every section asked for, with the machine line; what ``o3bench perf`` prints and ``--json`` writes.
    ``device`` is where the updates section runs (the other sections time CPU work)."""
    out: dict = {"machine": common.machine(), "torch_threads": 1}
    if torch.device(device).type == "cuda":
        out["accelerator"] = f"{torch.cuda.get_device_name(device)} (CUDA {torch.version.cuda})"
    if "updates" in sections:
        out["updates"] = measure_updates(names or algorithms.names(), shape[0], shape[1], blocks=blocks,
                                         block_seconds=block_seconds, bf16=bf16, device=device)
    if "peers" in sections:
        out["peers"] = measure_peers(shape[0], shape[1], blocks, block_seconds, d3rlpy_site, bf16=bf16)
    if "env" in sections:
        out["env"] = measure_env(task)
    if "data" in sections:
        out["data"] = measure_dataset(task)
    if "gemm" in sections:
        out["gemm"] = measure_gemm()
    if "kernels" in sections:
        out["kernels"] = measure_kernels(names or algorithms.names(), shape[0], shape[1], seconds=2 * block_seconds,
                                         rounds=blocks)
    return out


def render(result: dict) -> str:
    """The printed report: one line per entry, ratios against the reference of the same update."""
    lines = [f"machine: {result['machine']}, {result['torch_threads']} torch thread"]
    if "accelerator" in result:
        lines.append(f"accelerator: {result['accelerator']}")
    if "updates" in result:
        u = result["updates"]
        where = u.get("device", "cpu")
        per = "per CPU-s" if u.get("ratio_of", "steps_per_cpu_s") == "steps_per_cpu_s" else "wall-clock steps/s"
        lines.append(f"gradient steps on {where}, obs {u['shape']['obs_dim']} act {u['shape']['act_dim']}, "
                     f"{u['blocks']} alternating blocks of ~{u['block_seconds']:g} s each:")
        lines.append(f"  {'entry':24s} {'batch':>5s} {'steps/s':>9s} {'per CPU-s':>9s}  ratio ({per})")
        for name, r in u["rates"].items():
            ratio = u["ratios"].get(name)
            how = ""
            if ratio:
                word = "same update as" if ratio["same_update"] else "cost of one step against"
                how = f"{ratio['ratio']:6.2f}x  ({word} {ratio['against']})"
                if "over_float32" in ratio:
                    how += f", {ratio['over_float32']:.2f}x its float32"
            lines.append(f"  {name:24s} {r['batch_size']:5d} {r['steps_per_s']:9.1f} {r['steps_per_cpu_s']:9.1f}  {how}")
    if "peers" in result:
        p = result["peers"]
        lines.append(f"TD3+BC against d3rlpy and stacked seeds, obs {p['shape']['obs_dim']} act {p['shape']['act_dim']} "
                     f"(a step of an _x{p['seeds']} entry steps {p['seeds']} seeds):")
        for name, r in p["rates"].items():
            lines.append(f"  {name:24s} {r['batch_size']:5d} {r['steps_per_s']:9.1f} {r['steps_per_cpu_s']:9.1f}")
        for what, ratio in p["ratios"].items():
            lines.append(f"  {what}: {ratio:.2f}x (per CPU-s)")
        if p["d3rlpy_missing"]:
            lines.append(f"  {p['d3rlpy_missing']}")
    if "env" in result:
        e = result["env"]
        lines.append(f"environment {e['task']}: raw env.step {e['raw_steps_per_cpu_s']:,.0f} steps/CPU-s, evaluation "
                     f"path {e['eval_steps_per_cpu_s']:,.0f} ({e['eval_episodes']} episodes, random policy): "
                     f"{e['eval_to_raw']:.2f}x raw")
    if "data" in result:
        d = result["data"]
        lines.append(f"dataset rollouts {d['task']}: {d['transitions_per_cpu_s']:,.0f} transitions/CPU-s "
                     f"({d['episodes']} episodes, {d['transitions']} transitions)")
    if "gemm" in result:
        g = result["gemm"]
        lines.append(f"matrix product {'x'.join(map(str, g['shape']))}: float32 baddbmm {g['baddbmm_ms']:.2f} ms "
                     f"({g['float32_gflops']:.0f} GFLOP/s), {g['shape'][0]} x addmm {g['addmm_ms']:.2f} ms, bf16 baddbmm "
                     f"{g['bf16_baddbmm_ms']:.2f} ms (CPU time)")
    if "kernels" in result:
        k = result["kernels"]
        lines.append(f"where a step's time goes (float32, wall clock), obs {k['shape']['obs_dim']} act {k['shape']['act_dim']}, "
                     f"medians of {k['rounds']} rounds: matrix products' share (its range), their FLOP rate, the rate "
                     "if all else were free:")
        lines.append(f"  {'entry':24s} {'batch':>5s} {'ms/step':>8s} {'matmul':>7s} {'share':>6s} {'range':>9s} {'GFLOP/s':>8s} "
                     f"{'bound/s':>8s}  largest other operators (ms/step)")
        for name, r in k["algorithms"].items():
            other = ", ".join(f"{op.removeprefix('aten::')} {ms:.2f}" for op, ms in r["top_other_ops"][:3])
            lines.append(f"  {name:24s} {r['batch_size']:5d} {r['step_ms']:8.2f} {r['matmul_ms']:7.2f} "
                         f"{r['matmul_share']:6.2f} {r['share_range'][0]:4.2f}-{r['share_range'][1]:4.2f} {r['matmul_gflops']:8.1f} {r['bound_steps_per_s']:8.1f}  {other}")
    return "\n".join(lines) + "\n"
