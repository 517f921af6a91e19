"""The grid on Ray core: ``o3bench run --backend ray [--address ADDR]``.

The cell function is the local pool's (``bench.cell.run_cell``); only the way it is run changes. The
runner (``bench.runner.run_grid``) still decides what runs, keeps the training groups (a group's
leader trains, its other limits evaluate after it) and writes every record to the store itself, in
the driver, one transaction per record. ``RayPool`` stands in for the local ``WorkerPool``: each
job is one Ray task with the resources asked for (``--ray-cpus``, ``--ray-gpus``), retried by Ray
when its worker or node dies (``max_retries``); the retry resumes from the cell's last checkpoint,
which lives in a directory every node reads (``check_shared_checkpoint_dir`` refuses one that is
not). A cell that fails for its own reasons returns a failed record, as locally.

Datasets reach a worker by content hash: the driver builds each once (``cli.prepare_datasets``),
puts its bytes in Ray's object store, and a task whose node lacks the file (or holds another)
fetches them, checks their sha256 and writes them where that node's cells look for the dataset
(``ensure_dataset``). A node never builds a dataset itself.

Ray is optional (``pip install 'o3bench[ray]'``): this module imports it only when a Ray run starts.
"""

from __future__ import annotations

import hashlib
import os
import platform
import secrets
import socket
from dataclasses import dataclass
from pathlib import Path

from o3bench.bench.cell import Cell, failed_record, run_cell
from o3bench.bench.evaluate import EVAL_BATCH
from o3bench.bench.runner import WORKER_DEATHS_ALLOWED

INSTALL_HINT = "pip install 'o3bench[ray]' (or: pip install 'ray[default]>=2.9')"
MARKER_PREFIX = ".o3bench-shared-check-"
# The checkout the driver imports: a local Ray instance's workers import the same code.
PROJECT_ROOT = Path(__file__).resolve().parents[1]


class RayBackendError(ValueError):
    """A Ray run that cannot start as asked (the CLI prints it and exits with status 2)."""


class DatasetShipError(RuntimeError):
    """A node's copy of a dataset is not the driver's, and could not be made so."""


def import_ray():
    """The ``ray`` module, or a RayBackendError with the install hint."""
    try:
        import ray
    except ImportError as e:
        raise RayBackendError(f"--backend ray needs Ray, which is not installed ({e}); {INSTALL_HINT}") from None
    return ray


@dataclass(frozen=True)
class RayOptions:
    address: str | None = None  # None: $RAY_ADDRESS, else a local instance
    cpus: float = 1.0  # per task
    gpus: float = 0.0  # per task, fractional allowed
    max_retries: int = WORKER_DEATHS_ALLOWED  # as the local pool: a third death stores the cell as failed
    local_cpus: int | None = None  # CPUs of a local instance (None: Ray counts them)

    def problem(self) -> str | None:
        """What is wrong with these options, in the CLI's words, or None."""
        if not self.cpus > 0:
            return f"--ray-cpus must be > 0, got {self.cpus:g}"
        if not self.gpus >= 0:
            return f"--ray-gpus must be >= 0, got {self.gpus:g}"
        if self.max_retries < 0:
            return f"--ray-max-retries must be >= 0, got {self.max_retries}"
        return None


def connect(options: RayOptions) -> tuple[object, bool]:
    """Join the cluster at ``options.address`` (or ``$RAY_ADDRESS``), or start a local instance;
    returns (ray, whether this call started it). An instance this process already runs is reused."""
    ray = import_ray()
    if ray.is_initialized():
        return ray, False
    address = options.address or os.environ.get("RAY_ADDRESS") or None
    if address:
        try:
            ray.init(address=address, logging_level="WARNING")
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise RayBackendError(f"--address {address}: cannot join a Ray cluster there ({e}); start one with "
                                  f"`ray start --head` or `ray up`, or leave --address out for a local instance") from None
        return ray, True
    path = os.pathsep.join(p for p in (str(PROJECT_ROOT), os.environ.get("PYTHONPATH")) if p)
    ray.init(num_cpus=options.local_cpus, include_dashboard=False, logging_level="WARNING",
             runtime_env={"env_vars": {"PYTHONPATH": path}})
    return ray, True


def check_resources(ray, options: RayOptions) -> None:
    """Refuse tasks no node can ever hold (Ray would otherwise queue them forever)."""
    nodes = [n["Resources"] for n in ray.nodes() if n.get("Alive")]
    if any(r.get("CPU", 0) >= options.cpus and r.get("GPU", 0) >= options.gpus for r in nodes):
        return
    most = max(((r.get("CPU", 0), r.get("GPU", 0)) for r in nodes), default=(0, 0))
    raise RayBackendError(f"no Ray node offers --ray-cpus {options.cpus:g} and --ray-gpus {options.gpus:g} (the "
                          f"largest offers {most[0]:g} CPUs, {most[1]:g} GPUs); ask for less")


def _read_marker(path: str) -> tuple[str, str | None]:
    """On a node: (its host name, the marker's text, or None where it cannot read it)."""
    try:
        return socket.gethostname(), Path(path).read_text()
    except OSError:
        return socket.gethostname(), None


def _write_marker(checkpoint_dir: Path, token: str) -> Path:
    checkpoint_dir.mkdir(parents=True, exist_ok=True)
    marker = checkpoint_dir / f"{MARKER_PREFIX}{token}"  # a name of its own: two runs never share one
    marker.write_text(token)
    return marker


def check_shared_checkpoint_dir(ray, checkpoint_dir: Path, timeout_s: float = 120.0) -> None:
    """Write a marker with a fresh token into ``checkpoint_dir`` and have one task on every live
    node read it back: a directory some node does not see (a local disk, not a shared mount) is
    refused, since a retried cell must find the checkpoint its killed attempt wrote."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    token = secrets.token_hex(16)
    marker = _write_marker(checkpoint_dir, token)
    try:
        read = ray.remote(_read_marker)
        nodes = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
        refs = [read.options(num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False))
                .remote(str(marker)) for node in nodes]
        answers = ray.get(refs, timeout=timeout_s)
    finally:
        marker.unlink(missing_ok=True)
    blind = sorted({host for host, text in answers if text != token})
    if blind:
        raise RayBackendError(f"--checkpoint-dir {checkpoint_dir}: not shared with every Ray node ({', '.join(blind)} "
                              f"cannot read a marker the driver wrote there), so a retried cell could not resume; "
                              f"pass a directory every node mounts at the same path (NFS, a shared volume)")


def node_dataset_path(cell: Cell) -> Path:
    """Where a cell run on this node looks for its dataset (``tasks.datasets.builder.resolve``)."""
    from o3bench import tasks
    from o3bench.tasks.datasets import builder

    spec = tasks.get(cell.task)
    if cell.dataset in builder.PROFILES:
        return builder.dataset_path(spec.id, cell.dataset, cell.dataset_seed)
    if cell.dataset == "dsrl":
        dirs = builder.dsrl_dirs()
        found = [d / spec.dataset_name for d in dirs if (d / spec.dataset_name).exists()]
        return found[0] if found else dirs[0] / spec.dataset_name
    return Path(cell.dataset)


def ensure_dataset(cell: Cell, sha256: str, fetch) -> Path:
    """Make this node's copy of ``cell``'s dataset the driver's file, whose sha256 is ``sha256``:
    kept if it is, else written from ``fetch()`` (its bytes), checked first. A built profile in the
    node's cache that differs is replaced; a file a user placed (a path, a DSRL file) never is."""
    from o3bench.tasks.datasets import builder
    from o3bench.tasks.datasets.io import file_sha256

    target = node_dataset_path(cell)
    host = socket.gethostname()
    if target.exists():
        found = file_sha256(target)
        if found == sha256:
            return target
        if cell.dataset not in builder.PROFILES:
            raise DatasetShipError(f"{host}: {target} holds another file than the driver's (sha256 {found[:16]}, "
                                   f"the driver's {sha256[:16]}); make the nodes' copies equal or remove this one")
    data = fetch()
    if hashlib.sha256(data).hexdigest() != sha256:
        raise DatasetShipError(f"{host}: the bytes of {target.name} arrived with another sha256 than the driver's")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f"{target.name}.{os.getpid()}.partial")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    return target


def ray_cell(job: dict) -> dict:
    """One Ray task: the node's dataset made the driver's, then ``run_cell``; returns its record."""
    import torch

    torch.set_num_threads(1)
    cell = job["cell"]
    if os.path.isdir(job["cwd"]):  # relative dataset paths mean what they mean to the driver
        os.chdir(job["cwd"])
    sha256 = job["dataset_sha256"]
    try:
        if sha256 is not None:
            ensure_dataset(cell, sha256, lambda: _ray().get(job["dataset_bytes"][0]))
    except (DatasetShipError, OSError) as e:
        return failed_record(cell, f"dataset: {e}")
    record = run_cell(cell, job["checkpoint_dir"], log=print, evaluate_only=job["evaluate_only"],
                      eval_batch=job["eval_batch"], device=job["device"])
    used = (record.get("dataset") or {}).get("file_sha256")
    if record["status"] == "ok" and sha256 is not None and used != sha256:  # e.g. rebuilt under other code
        return failed_record(cell, f"dataset: {platform.node()} trained on a file of sha256 {str(used)[:16]}, "
                                   f"not the driver's {sha256[:16]}")
    return record


def _ray():
    import ray

    return ray


class RayPool:
    """``bench.runner``'s pool interface on Ray tasks: ``submit`` a (cell, evaluate_only) job,
    ``results`` blocks until some finish. A task whose worker died more often than Ray retries it
    comes back as that cell's failed record."""

    def __init__(self, ray, options: RayOptions, checkpoint_dir: str | Path, datasets: dict,
                 eval_batch: int = EVAL_BATCH, device: str = "cpu") -> None:
        """``datasets``: (task, source, dataset seed) -> (the file's sha256, its bytes' object ref)."""
        self.ray, self.options, self.datasets = ray, options, datasets
        self.checkpoint_dir = str(Path(checkpoint_dir).resolve())
        self.eval_batch, self.device = eval_batch, device
        self.task = ray.remote(ray_cell).options(num_cpus=options.cpus, num_gpus=options.gpus,
                                                 max_retries=options.max_retries, retry_exceptions=False)
        # Enough in flight to keep every slot busy, few enough that "stored meanwhile by another run"
        # is checked close to when a cell starts.
        slots = int(ray.cluster_resources().get("CPU", 1) // options.cpus)
        self.size = max(1, 2 * slots)
        self.busy: dict = {}  # object ref -> job

    def can_take(self) -> bool:
        return len(self.busy) < self.size

    def submit(self, job) -> None:
        cell, evaluate_only = job
        sha256, data = self.datasets.get((cell.task, cell.dataset, cell.dataset_seed), (None, None))
        payload = {"cell": cell, "checkpoint_dir": self.checkpoint_dir, "evaluate_only": evaluate_only,
                   "eval_batch": self.eval_batch, "device": self.device, "cwd": os.getcwd(),
                   # In a list, so Ray hands the task the reference and the bytes move only if it needs them.
                   "dataset_sha256": sha256, "dataset_bytes": [data]}
        self.busy[self.task.remote(payload)] = job

    def results(self) -> list[tuple]:
        """Block until a task ends: [(job, record, None)], the runner's shape (no death left to retry)."""
        self.ray.wait(list(self.busy), num_returns=1)
        ready, _ = self.ray.wait(list(self.busy), num_returns=len(self.busy), timeout=0)  # every one done by now
        out = []
        for ref in ready:
            job = self.busy.pop(ref)
            try:
                record = self.ray.get(ref)
            except self.ray.exceptions.RayTaskError as e:  # the task raised (run_cell never does): not retried
                record = failed_record(job[0], f"its Ray task raised {str(e.cause or e).strip()[:300]!r} (is o3bench "
                                               f"installed on every node, from the driver's revision?)")
            except self.ray.exceptions.RayError as e:  # its worker or node died on every try
                reason = str(e).strip().splitlines()[0][:300] if str(e).strip() else type(e).__name__
                record = failed_record(job[0], f"its Ray task failed {self.options.max_retries + 1} times "
                                               f"(last: {type(e).__name__}: {reason}; out of memory, or a node lost?)")
            out.append((job, record, None))
        return out

    def close(self) -> None:
        for ref in self.busy:  # interrupted: cells in flight resume from their checkpoints
            self.ray.cancel(ref, force=True)
        self.busy.clear()


def put_datasets(ray, cells: list[Cell]) -> dict:
    """The driver's datasets of ``cells`` (already built), each put once in the object store:
    (task, source, dataset seed) -> (sha256, object ref of the file's bytes)."""
    from o3bench import tasks
    from o3bench.tasks.datasets.builder import resolve

    out = {}
    for task, source, seed in sorted({(c.task, c.dataset, c.dataset_seed) for c in cells}):
        data = resolve(tasks.get(task).id, source, seed, build_missing=False).read_bytes()
        out[(task, source, seed)] = (hashlib.sha256(data).hexdigest(), ray.put(data))
    return out
