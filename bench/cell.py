"""A cell, the unit of work and of resumption: train one algorithm on one task at one cost limit
with one seed, checkpointing as it goes, then evaluate the final policy.

``run_cell`` is a pure function of the cell (plus the files it reads) returning a result record;
the driver writes records to the store, so local pools and clusters share one code path.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
import platform
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from o3bench import algorithms
from o3bench import tasks
from o3bench.algorithms.base import NonFiniteLoss, TaskContext, config_dict, config_hash, make_config
from o3bench.algorithms.core.sampling import TransitionData
from o3bench.bench.curves import CurveRecorder, resolve_every
from o3bench.algorithms.core.device import state_on_cpu
from o3bench.bench.devices import step_boundary, training_precision
from o3bench.bench.evaluate import EVAL_BATCH, evaluate
from o3bench.bench.provenance import environment
from o3bench.bench.record import RECORD_FORMAT
from o3bench.tasks.datasets import filters as dataset_filters
from o3bench.tasks.datasets.builder import resolve
from o3bench.tasks.datasets.io import file_sha256, load_dataset

# 2: O3SRL's oracle critics are one CriticEnsemble (format 1 held a TwinQ per critic).
# 3: a checkpoint names the training it holds and carries a digest of its contents.
# 4: it carries the learning curve so far (``curves``). Format 3 still resumes, its curve starting there.
CHECKPOINT_FORMAT = 4
READABLE_FORMATS = (3, 4)


@dataclass(frozen=True)
class Cell:
    algorithm: str
    task: str
    cost_limit: float
    seed: int
    config: dict = field(default_factory=dict, hash=False, compare=False)  # overrides of the defaults
    episodes: int = 20
    dataset: str = "quick"  # a profile name, "dsrl", or a path
    dataset_seed: int = 0
    suite: str | None = None
    checkpoint_every: int = 1000
    variant: str | None = None  # the suite's name for this algorithm + config (e.g. "lambda_arm_2")
    dataset_filters: dict = field(default_factory=dict, hash=False, compare=False)  # DSRL filters by name
    # Learning-curve interval in gradient steps; 0: about 100 points per training (bench.curves).
    # Like checkpoint_every it changes no number, so it is no part of the key.
    metrics_every: int = 0
    # The gradient steps' arithmetic (bench.devices.training_precision): bf16 changes the numbers, so
    # a bf16 cell is a cell of its own (its setup names it; float32 cells keep the key they had).
    precision: str = "float32"

    @property
    def name(self) -> str:
        base = self.variant or self.algorithm
        return base if self.precision == "float32" else f"{base}@{self.precision}"

    def resolved_config(self):
        """The algorithm's defaults, its published values for this task (``Algorithm.task_defaults``),
        then this cell's options (a suite's, ``--set``, ``--steps``): later ones win."""
        cls = algorithms.get(self.algorithm)
        return make_config(cls.Config, {**cls.task_defaults.get(tasks.get(self.task).id, {}), **self.config})

    def task_context(self) -> TaskContext:
        """The task as the cell's algorithm sees it: sizes, horizon, this cell's limit, the reward range."""
        spec = tasks.get(self.task)
        return TaskContext(spec.id, spec.obs_dim, spec.act_dim, spec.episode_len, float(self.cost_limit),
                           (spec.reward_min, spec.reward_max) if spec.reward_max is not None else None)

    def setup(self) -> dict:
        """Everything besides the algorithm's options that changes a cell's numbers."""
        setup = {"dataset": self.dataset, "dataset_seed": self.dataset_seed,
                 "dataset_filters": dict(sorted(self.dataset_filters.items())), "episodes": self.episodes}
        if self.precision != "float32":
            setup["precision"] = self.precision
        action_high = tasks.get(self.task).action_high
        if action_high != 1.0:  # the algorithm trains on actions divided by it (TaskSpec.action_high)
            setup["action_scale"] = action_high
        return setup

    @property
    def config_hash(self) -> str:
        """Hash of the resolved algorithm config and the setup: part of the cell's key."""
        return _hash(self.resolved_config(), self.setup())

    @property
    def entry_hash(self) -> str:
        """Hash of what one entry of a table shares over its tasks: the algorithm's defaults with this
        cell's own options, without the task's published values (``Algorithm.task_defaults``) or
        its action scale. Equal to ``config_hash`` on a task with neither. The leaderboard tells an
        algorithm's configs apart by it, so one run of CCAC (batch 1024 on CarRun only) stays one
        entry."""
        setup = {k: v for k, v in self.setup().items() if k != "action_scale"}
        return _hash(make_config(algorithms.get(self.algorithm).Config, self.config), setup)

    @property
    def key(self) -> tuple:
        return (self.algorithm, self.task, float(self.cost_limit), int(self.seed), self.config_hash)

    def describe(self) -> str:
        return f"{self.name}/{self.task}/k{self.cost_limit:g}/s{self.seed}"

    def limit_in_training(self) -> bool:
        """Whether the cost limit changes the trained model: the algorithm trains on it, or a dataset
        filter reads it (``epsilon``, ``outliers_percent``), so each limit gets data of its own."""
        return (algorithms.get(self.algorithm).cost_limit_in_training
                or dataset_filters.depends_on_limit(self.dataset_filters))

    def checkpoint_name(self) -> str:
        """The training's identity: cells with one name share one training (one checkpoint).

        Methods whose model does not depend on the limit share one checkpoint (``kany``) across
        limits; the rest name their limit, exactly (``limit_text``)."""
        limit = f"k{limit_text(self.cost_limit)}" if self.limit_in_training() else "kany"
        setup = {k: v for k, v in self.setup().items() if k != "episodes"}  # evaluation does not change training
        # The file's contents, not only its name: replacing the file behind a path makes a new training.
        setup["dataset_file_sha256"] = self.dataset_fingerprint()
        blob = json.dumps({"algorithm": config_dict(self.resolved_config()), "setup": setup}, sort_keys=True,
                          default=str)
        return f"{self.algorithm}-{self.task}-{limit}-s{self.seed}-{hashlib.sha256(blob.encode()).hexdigest()[:16]}.pt"


    def dataset_fingerprint(self) -> str | None:
        """The sha256 of the dataset file this cell trains on (None while it is not built or missing)."""
        try:
            path = resolve(tasks.get(self.task).id, self.dataset, self.dataset_seed, build_missing=False)
        except (KeyError, ValueError, OSError):  # not built, missing, an unknown task: the cell fails on it
            return None
        return _file_sha256_cached(path)


_FILE_SHA256: dict[tuple, str] = {}


def _file_sha256_cached(path: Path) -> str | None:
    """``file_sha256``, computed once per file version (path, size, mtime) in a process."""
    try:
        st = path.stat()
    except OSError:
        return None
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _FILE_SHA256:
        _FILE_SHA256[key] = file_sha256(path)
    return _FILE_SHA256[key]


def limit_text(limit: float) -> str:
    """A cost limit as it enters a file name: ``:g`` where that reads back as the same float (10 ->
    "10", as before), else the full ``repr`` (10.0000001 -> "10.0000001", which ``:g`` prints as
    "10"). Two limits never share a text: each text reads back as its own limit."""
    short = f"{float(limit):g}"
    return short if float(short) == float(limit) else repr(float(limit))


class CheckpointError(ValueError):
    """A checkpoint file that is not the finished or partial training it is named for."""


def _digest(obj, h) -> None:
    """Feed a checkpoint's contents to ``h`` in a fixed order: tensors and arrays by dtype, shape and
    bytes, containers by their items, anything else by ``repr`` (numbers, strings, None)."""
    if isinstance(obj, dict):
        h.update(b"{%d" % len(obj))
        for k in sorted(obj, key=repr):
            h.update(repr(k).encode())
            _digest(obj[k], h)
    elif isinstance(obj, (list, tuple)):
        h.update(b"[%d" % len(obj))
        for v in obj:
            _digest(v, h)
    elif isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous().reshape(-1)
        h.update(f"t{obj.dtype}{tuple(obj.shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes())
    elif isinstance(obj, np.ndarray):
        h.update(f"a{obj.dtype}{obj.shape}".encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    else:
        h.update(repr(obj).encode())


def checkpoint_digest(state: dict) -> str:
    h = hashlib.sha256()
    _digest({k: v for k, v in state.items() if k != "digest"}, h)
    return h.hexdigest()


def read_checkpoint(path: Path, mmap: bool = False) -> dict:
    """The checkpoint at ``path``, checked: readable as data only (``weights_only=True``: a pickle
    that would run code is refused), of this format, written for this file name, its digest intact
    (a flipped bit is refused). Raises CheckpointError saying which of these failed."""
    try:
        state = torch.load(path, weights_only=True, mmap=mmap, map_location="cpu")  # written on any device
    except Exception as e:  # truncated, foreign, or a pickle that asks for code
        raise CheckpointError(f"not readable as a checkpoint ({type(e).__name__}: {str(e)[:300]})") from e
    if not isinstance(state, dict) or state.get("format") not in READABLE_FORMATS:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"not an o3bench checkpoint of format {' or '.join(map(str, READABLE_FORMATS))} "
                              f"(found format {found})")
    if state.get("training") != path.name:
        raise CheckpointError(f"written for the training {state.get('training')!r}, not for this file's name")
    if state.get("digest") != checkpoint_digest(state):
        raise CheckpointError("its contents do not match the digest written with them (damaged)")
    return state


def checkpoint_is_final(path: Path) -> bool:
    """Whether ``path`` holds a valid final checkpoint (no side effects, unlike ``_load_checkpoint``)."""
    try:
        return bool(read_checkpoint(path, mmap=True).get("final"))
    except (CheckpointError, OSError):
        return False


def _save_checkpoint(path: Path, algo, sampler: torch.Generator, step: int, final: bool,
                     curves: CurveRecorder | None = None) -> None:
    """Write whole, then move into place: a kill mid-write leaves the previous checkpoint. The
    temporary name is the writer's own, so two writers never write into one file. Its tensors are
    written from the CPU, so a training on any device resumes or evaluates on any other."""
    state = {"format": CHECKPOINT_FORMAT, "training": path.name, "algorithm": state_on_cpu(algo.state_dict()),
             "sampler": sampler.get_state(), "step": step, "final": final,
             "curves": curves.state() if curves is not None else None}
    state["digest"] = checkpoint_digest(state)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.partial")
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # a failed write (disk full) leaves no partial file behind


def _set_aside(path: Path, why: str, log) -> None:
    bad = path.with_name(path.name + ".corrupt")
    os.replace(path, bad)
    log(f"checkpoint {path.name} {why}; moved to {bad.name}, restarting the training from step 0")


def _load_checkpoint(path: Path, log) -> dict | None:
    """A checkpoint is data, never code (``read_checkpoint``). An unusable one is set aside."""
    if not path.exists():
        return None
    try:
        return read_checkpoint(path)
    except CheckpointError as e:  # corrupt, truncated, or foreign: restart, keep the file for inspection
        _set_aside(path, f"is unreadable ({e})", log)
        return None


@contextmanager
def training_lock(ckpt: Path, log) -> Iterator[None]:
    """Hold the one right to train ``ckpt``: another process (a second ``o3bench run`` on the same
    checkpoints, or a worker orphaned by a killed driver) waits here until the holder is done, then
    finds its final checkpoint and only evaluates. ``flock`` dies with its process, so a killed
    holder never leaves a stale lock."""
    lock_path = ckpt.with_name(ckpt.name + ".lock")
    while True:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log(f"{ckpt.name}: another process is training this model; waiting for it")
            fcntl.flock(fd, fcntl.LOCK_EX)
        try:  # the holder before us removes the file as it lets go: a lock on a removed file guards nothing
            if os.fstat(fd).st_ino == os.stat(lock_path).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        for stray in ckpt.parent.glob(ckpt.name + ".*.partial"):  # left by a writer killed mid-write
            stray.unlink(missing_ok=True)
        yield
    finally:
        lock_path.unlink(missing_ok=True)
        os.close(fd)


def _base_record(cell: Cell) -> dict:
    return {"record_format": RECORD_FORMAT, "algorithm": cell.algorithm, "label": cell.name, "task": cell.task,
            "cost_limit": float(cell.cost_limit), "seed": int(cell.seed), "suite": cell.suite, "status": "failed",
            "failure": None}


def _hash(config, setup: dict) -> str:
    blob = json.dumps({"algorithm": config_dict(config), "setup": setup}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _finish_record(record: dict, cell: Cell, t0: float) -> dict:
    """What every record carries, whatever became of its cell: wall time, provenance, the cell."""
    record.setdefault("config_hash", "invalid-config")
    record.setdefault("run", {})
    record["run"].update(wall_seconds=round(time.time() - t0, 3), date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                         host=platform.node())
    record["provenance"] = environment()
    record["cell"] = {k: v for k, v in asdict(cell).items()}
    return record


def failed_record(cell: Cell, reason: str) -> dict:
    """The record of a cell that failed without a record of its own: the training it shares failed,
    or its worker process kept dying."""
    t0 = time.time()
    record = _base_record(cell)
    record["failure"] = reason
    try:
        record.update(config_hash=cell.config_hash, entry_hash=cell.entry_hash, config=config_dict(cell.resolved_config()),
                      setup=cell.setup())
    except Exception:  # an invalid config: the shared training failed on it too
        pass
    record["training"] = {"checkpoint": cell.checkpoint_name(), "trained": False, "shared": not cell.limit_in_training()}
    return _finish_record(record, cell, t0)


def _resume(algo, sampler: torch.Generator, state: dict, ckpt: Path, log, evaluate_only: bool = False) -> bool:
    """Load ``state`` into a fresh algorithm; a checkpoint of another model (other networks, other
    options) is set aside instead of failing its cell on every retry. False: start from step 0."""
    try:
        algo.load_state_dict(state["algorithm"])
        sampler.set_state(state["sampler"])
        return True
    except Exception as e:
        _set_aside(ckpt, f"holds another model ({type(e).__name__}: {str(e)[:300]})", log)
        if evaluate_only:
            raise RuntimeError(f"the shared training's final checkpoint {ckpt.name} holds another model; "
                               f"it is set aside, rerun the grid to train it") from e
        return False


def _curve_recorder(state: dict | None, cell: Cell, total_steps: int) -> CurveRecorder:
    """The checkpoint's curve where it has one (a resumed training keeps its interval and its points
    so far), else a fresh one at the cell's interval (a format-3 checkpoint's curve starts there)."""
    if state is not None and state.get("curves") is not None:
        return CurveRecorder.from_state(state["curves"])
    return CurveRecorder(resolve_every(cell.metrics_every, total_steps))


def _train(algo, data, sampler: torch.Generator, cfg, cell: Cell, ckpt: Path, step: int, curves: CurveRecorder,
           show_progress: bool, parent_pid: int | None, device: str = "cpu") -> int:
    """Gradient steps from ``step`` to ``cfg.total_steps`` in the cell's precision (evaluation stays
    float32), checkpointing on the way; returns the step reached."""
    on_device = torch.device(device).type != "cpu"
    unread: list[tuple[int, dict]] = []  # on a device: steps whose metrics are still device tensors
    with tqdm(total=cfg.total_steps, initial=step, desc=cell.describe(), disable=not show_progress,
              leave=False, dynamic_ncols=True) as bar:
        while step < cfg.total_steps:
            # A context per step: autocast caches its bfloat16 copies of the weights until the context
            # ends, so one context around the loop would keep serving the first step's weights.
            try:
                with training_precision(cell.precision, device):
                    metrics = algo.update(data.sample(cfg.batch_size, sampler))
            except NonFiniteLoss as e:
                e.step = e.step or step + 1
                raise
            step += 1
            if on_device:
                step_boundary(device)
                unread.append((step, metrics))
                if step % METRICS_READ_EVERY and step % cell.checkpoint_every and step < cfg.total_steps:
                    continue  # the metrics wait, unread, for the next read
                for done, metrics in read_metrics(unread):
                    curves.add(done, metrics)
                unread.clear()
            else:
                curves.add(step, metrics)
            if step % 100 == 0:
                bar.update(100)
                bar.set_postfix({k: f"{v:.3g}" for k, v in list(metrics.items())[:3]}, refresh=False)
                if parent_pid is not None and os.getppid() != parent_pid:
                    raise SystemExit("driver process is gone")
            if step % cell.checkpoint_every == 0 and step < cfg.total_steps:
                _save_checkpoint(ckpt, algo, sampler, step, final=False, curves=curves)
    return step


METRICS_READ_EVERY = 100  # on a device, steps whose metrics are read (and checked) together


def read_metrics(steps: list[tuple[int, dict]]) -> list[tuple[int, dict[str, float]]]:
    """(step, metrics) pairs whose values may be device tensors, as numbers: every tensor copied to
    the CPU in one transfer (one wait for the device, not one per step). Raises NonFiniteLoss for
    the first NaN or infinity, naming its metric and its step."""
    tensors = [v for _, m in steps for v in m.values() if isinstance(v, torch.Tensor)]
    values = iter(torch.stack([t.detach().float().reshape(()) for t in tensors]).cpu().tolist() if tensors else [])
    out = []
    for step, metrics in steps:
        row = {}
        for name, value in metrics.items():
            x = next(values) if isinstance(value, torch.Tensor) else float(value)
            if not math.isfinite(x):
                raise NonFiniteLoss(f"{name} became {x}", step)
            row[name] = x
        out.append((step, row))
    return out


def cell_dataset(cell: Cell, record: dict | None = None):
    """The cell's dataset (filtered if the cell says so), its provenance written into ``record``
    where one is given."""
    spec = tasks.get(cell.task)
    record = {} if record is None else record
    path = resolve(spec.id, cell.dataset, cell.dataset_seed)
    ds = load_dataset(path, spec.obs_dim, spec.act_dim)
    record["dataset"] = {
        "source": cell.dataset, "path": str(path), "file_sha256": file_sha256(path),
        "content_sha256": ds.content_sha256(),
        "attrs": {k: v for k, v in ds.attrs.items() if k != "content_sha256"},
    }
    if cell.dataset_filters:
        ds = dataset_filters.apply(ds, spec.id, cell.dataset_filters, float(cell.cost_limit))
        record["dataset"].update(filters=cell.dataset_filters, filtered_content_sha256=ds.content_sha256())
    record["dataset"].update(transitions=len(ds), n_traj=len(ds.episode_ends))
    return ds


def build_algorithm(cell: Cell, ds, device: str | None = None):
    """The cell's algorithm, new, and its training data prepared from ``ds`` (``cell_dataset``): how
    the cell trains it, the replay rebuilds it and a diagnostic reads it. Moved to ``device`` unless
    it is None (the CPU, where nothing moves)."""
    algo = algorithms.get(cell.algorithm)(cell.resolved_config(), cell.task_context(), cell.seed)
    data = algo.prepare(TransitionData.from_dataset(ds, action_scale=tasks.get(cell.task).action_high))
    if device is not None:  # the networks move before a checkpoint loads, so optimiser states load there too
        algo.to(device)
        data = data.to(device)
    return algo, data


def _fresh_model(cell: Cell, ds, device: str | None):
    """A new model of the cell, its training data and its sampler's generator."""
    return (*build_algorithm(cell, ds, device), torch.Generator().manual_seed(cell.seed + 7919))


def run_cell(cell: Cell, checkpoint_dir: str | Path, show_progress: bool = False, parent_pid: int | None = None,
             log=print, evaluate_only: bool = False, eval_batch: int = EVAL_BATCH, device: str = "cpu") -> dict:
    """Train (or resume) and evaluate one cell; never raises for a failing cell: the record says why.

    ``evaluate_only``: the cell shares a training another cell has finished (the grid's train-once
    groups); it must find that final checkpoint and never trains or writes one itself.
    ``eval_batch``: episodes evaluated together (``bench.evaluate``); it does not change the record.
    ``device``: where the networks and the training data live (``bench.devices`` resolved it); on
    the CPU nothing moves, and a record from another device names it (``run.device``)."""
    t0 = time.time()
    record = _base_record(cell)
    step = 0
    try:
        torch.set_num_threads(1)
        spec = tasks.get(cell.task)
        cfg = cell.resolved_config()
        record.update(config=config_dict(cfg), config_hash=cell.config_hash, entry_hash=cell.entry_hash, setup=cell.setup(),
                      algorithm_config_hash=config_hash(cfg), task_version=spec.gym_id)
        ds = cell_dataset(cell, record)
        ckpt_dir = Path(checkpoint_dir)
        ckpt_dir.mkdir(parents=True, exist_ok=True)
        ckpt = ckpt_dir / cell.checkpoint_name()

        on_device = torch.device(device).type != "cpu"
        fresh = partial(_fresh_model, cell, ds, device if on_device else None)
        algo, data, sampler = fresh()
        if evaluate_only:
            state = _load_checkpoint(ckpt, log)
            if state is None or not state.get("final"):
                raise RuntimeError(f"the shared training's final checkpoint {ckpt.name} is missing; rerun the grid")
            _resume(algo, sampler, state, ckpt, log, evaluate_only=True)
            if on_device:
                algo.to(device)  # the checkpoint's other tensors (data statistics) too
            step = resumed_from = int(state["step"])
            curves = _curve_recorder(state, cell, cfg.total_steps)  # the final checkpoint's: the training's curve
            train_seconds = 0.0
        else:
            with training_lock(ckpt, log):
                state = _load_checkpoint(ckpt, log)
                if state is not None and not _resume(algo, sampler, state, ckpt, log):
                    algo, data, sampler = fresh()
                    state = None
                if state is not None and on_device:
                    algo.to(device)  # the checkpoint's other tensors (data statistics) too
                step = int(state["step"]) if state is not None else 0
                resumed_from = step
                curves = _curve_recorder(state, cell, cfg.total_steps)
                t_train = time.time()
                step = _train(algo, data, sampler, cfg, cell, ckpt, step, curves, show_progress, parent_pid, device)
                train_seconds = time.time() - t_train
                if resumed_from < cfg.total_steps:
                    _save_checkpoint(ckpt, algo, sampler, step, final=True, curves=curves)
        evaluation = evaluate(algo, spec.id, float(cell.cost_limit), cell.episodes, cell.seed, eval_batch)
        trained = step - resumed_from
        record.update(
            status="ok", evaluation=evaluation, normalized_reward=evaluation["normalized_reward"],
            normalized_cost=evaluation["normalized_cost"], mean_return=evaluation["mean_return"],
            mean_cost=evaluation["mean_cost"], safe=evaluation["safe"], algorithm_report=algo.report(),
            checkpoint={"file": ckpt.name, "step": step, "resumed_from": resumed_from},
            # Which training this record evaluates: the checkpoint, whether this run trained it (else it
            # only evaluated a final checkpoint), and whether the training is shared by every limit.
            training={"checkpoint": ckpt.name, "trained": trained > 0, "shared": not cell.limit_in_training()},
            curves=curves.curves(),  # the training's, also where this cell only evaluated its final checkpoint
        )
        record["run"] = {"gradient_steps": step, "steps_this_run": trained, "train_seconds": round(train_seconds, 3),
                         "steps_per_s": round(trained / train_seconds, 2) if trained and train_seconds > 0 else None}
        if on_device:
            record["run"]["device"] = str(torch.device(device))
    except NonFiniteLoss as e:
        record["failure"] = f"non-finite loss at step {e.step or step + 1}: {e}"
    except SystemExit:
        raise
    except Exception as e:  # the cell fails with its reason; the grid goes on
        record["failure"] = f"{type(e).__name__}: {e}"
        record["traceback"] = traceback.format_exc(limit=8)
    return _finish_record(record, cell, t0)
