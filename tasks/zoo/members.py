"""A task's zoo on disk: the manifest and its lock, each member's files and training lock, what
counts as the zoo (complete members), and the member lifecycle of `o3bench zoo status|stop|finish`."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

from o3bench import tasks
from o3bench.tasks.zoo.policy import ZooPolicy
from o3bench.tasks.zoo.schedule import LEGACY_RECIPE, ZooSchedule

ZOO_DIR = Path(__file__).parent  # the committed zoo: one folder per task beside these modules
MANIFEST = "manifest.json"


def _write_whole(path: Path, write) -> None:
    """``write(file)`` into ``<path>.partial``, then move it into place: a job killed mid-write
    leaves the previous file whole, never a half-written one under the real name."""
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as f:
        write(f)
    os.replace(partial, path)


def _write_json(path: Path, data: dict) -> None:
    _write_whole(path, lambda f: f.write(json.dumps(data, indent=1).encode()))


def _member_files(base: Path, seed: int) -> tuple[Path, Path, Path]:
    """A member's local, uncommitted files: resume state, kept replay buffer, stop request."""
    return base / f"resume_s{seed}.pt", base / f"replay_s{seed}.npz", base / f"stop_s{seed}"


def _read_manifest(path: Path, task_id: str) -> dict:
    """The manifest as stored, every member included; an empty one for a task without a zoo yet."""
    return json.loads(path.read_text()) if path.exists() else {
        "task": task_id, "algorithm": "sb3-ppo-pid-lagrangian", "checkpoints": [],
    }


def _update_manifest(path: Path, task_id: str, change) -> dict:
    """Read the manifest from disk, apply ``change`` (which edits it in place) and write it back,
    all under an exclusive lock: members of one task training at once each write only their own
    entries, and none overwrites what another wrote since it started."""
    import fcntl

    with open(path.with_name(path.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            manifest = _read_manifest(path, task_id)
            change(manifest)
            _write_json(path, manifest)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return manifest


def load_manifest(task_id: str, zoo_dir: Path = ZOO_DIR) -> dict:
    """The zoo's manifest, restricted to complete members: a member still training (or
    interrupted) in the background is not part of the zoo yet, so builds, their staleness check
    and the coverage tables see the same zoo before and after its checkpoints land."""
    path = Path(zoo_dir) / task_id / MANIFEST
    if not path.exists():
        raise FileNotFoundError(
            f"no behaviour zoo for {task_id} at {path.parent}; train one with `o3bench zoo train {task_id}`"
        )
    manifest = json.loads(path.read_text())
    members = manifest.get("members", {})
    complete = {seed for seed, member in members.items() if member.get("complete")}
    if len(complete) < len(members):
        manifest["members"] = {seed: m for seed, m in members.items() if seed in complete}
        manifest["checkpoints"] = [c for c in manifest["checkpoints"] if str(c["seed"]) in complete]
    return manifest


def load_zoo(task_id: str, zoo_dir: Path = ZOO_DIR, manifest: dict | None = None) -> list[ZooPolicy]:
    """The zoo's checkpoints as policies; pass the ``manifest`` already read so that the policies
    and the manifest recorded beside them come from one reading (a member may complete between two)."""
    manifest = load_manifest(task_id, zoo_dir) if manifest is None else manifest
    base = Path(zoo_dir) / task_id
    return [ZooPolicy.load(base / c["file"], c) for c in manifest["checkpoints"]]


def _recorded_schedule(member: dict) -> ZooSchedule:
    """A member's schedule as its manifest entry records it (JSON lists back to tuples)."""
    recorded = {k: tuple(v) if isinstance(v, list) else v for k, v in member["schedule"].items()}
    return ZooSchedule(**{**LEGACY_RECIPE, **recorded})  # members older than the recipe keys


def _free_seed(members: dict, seed: int) -> int:
    """The first member seed above ``seed`` that the manifest does not hold yet."""
    return next(s for s in range(seed + 1, seed + 1000) if str(s) not in members)


def _training_lock_file(base: Path, seed: int) -> Path:
    return base / f"training_s{seed}.lock"


@contextlib.contextmanager
def _training_lock(base: Path, seed: int, task_id: str):
    """Held while member ``seed`` trains (an exclusive lock on ``training_s<seed>.lock``, released
    by the OS if the job dies): a second job of the same member, or finishing a member that is
    still training, is refused instead of interleaving two runs' checkpoints and resume state."""
    import fcntl

    with open(_training_lock_file(base, seed), "a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip() or "another process"
            raise ValueError(f"zoo member s{seed} of {task_id} is training now ({holder}); `o3bench zoo stop {task_id} "
                             f"--seed {seed}` stops it at its next checkpoint") from None
        lock.seek(0)
        lock.truncate()
        lock.write(f"pid {os.getpid()}")
        lock.flush()
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _is_training(base: Path, seed: int) -> bool:
    """Whether a job holds member ``seed``'s training lock now (see :func:`_training_lock`)."""
    import fcntl

    path = _training_lock_file(base, seed)
    if not path.exists():
        return False
    with open(path, "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(lock, fcntl.LOCK_UN)
    return False


def member_status(task_id: str, zoo_dir: Path = ZOO_DIR) -> list[dict]:
    """Every member of a task's zoo as stored, complete or not: its learner, steps reached (its last
    checkpoint) out of its budget, that checkpoint's return and cost, and what a resume would use."""
    spec = tasks.get(task_id)
    base = Path(zoo_dir) / spec.id
    manifest = _read_manifest(base / MANIFEST, spec.id)
    rows = []
    for seed, member in sorted(manifest.get("members", {}).items(), key=lambda kv: int(kv[0])):
        own = [c for c in manifest["checkpoints"] if str(c["seed"]) == seed]
        last = max(own, key=lambda c: c["steps"]) if own else None
        sched = member.get("schedule", {})
        resume, replay, _ = _member_files(base, int(seed))
        rows.append({
            "seed": int(seed), "learner": sched.get("learner", "ppo"), "complete": bool(member.get("complete")),
            "steps": last["steps"] if last else 0, "total_steps": sched.get("total_steps"),
            "checkpoints": len(own), "mean_return": last["mean_return"] if last else None,
            "mean_cost": last["mean_cost"] if last else None,
            "max_cost": max(c["mean_cost"] for c in own) if own else None,
            "forked_from": member.get("forked_from"), "training": _is_training(base, int(seed)),
            "resumable": resume.exists(), "replay_kept": replay.exists(),
        })
    return rows


def _unfinished_member(task_id: str, seed: int, zoo_dir: Path, action: str, when_complete: str):
    """(spec, the task's zoo folder, member ``seed``'s manifest entry) for an ``action`` on a member
    that must exist and not be complete; refused by name otherwise."""
    spec = tasks.get(task_id)
    base = Path(zoo_dir) / spec.id
    member = _read_manifest(base / MANIFEST, spec.id).get("members", {}).get(str(seed))
    if member is None:
        raise ValueError(f"{spec.id} has no zoo member s{seed} to {action}")
    if member.get("complete"):
        raise ValueError(f"zoo member s{seed} of {spec.id} {when_complete}")
    return spec, base, member


def finish_member(task_id: str, seed: int, zoo_dir: Path = ZOO_DIR) -> dict:
    """End a stopped or interrupted member at its last checkpoint: its budget becomes that step,
    it is complete (so its checkpoints join the zoo and its datasets), and its resume state and
    replay buffer are deleted. Refused while it trains. Returns its manifest entry."""
    spec, base, _ = _unfinished_member(task_id, seed, zoo_dir, "finish", "is already complete")
    path = base / MANIFEST
    with _training_lock(base, seed, spec.id):
        def finish(m: dict) -> None:
            own = [c["steps"] for c in m["checkpoints"] if c["seed"] == seed]
            if not own:
                raise ValueError(f"zoo member s{seed} of {spec.id} has no checkpoint yet; train it further or delete its "
                                 "manifest entry")
            entry = m["members"][str(seed)]
            entry["schedule"]["total_steps"] = max(own)
            entry["complete"] = True

        manifest = _update_manifest(path, spec.id, finish)
        for local in _member_files(base, seed):
            local.unlink(missing_ok=True)
    return manifest["members"][str(seed)]


def request_stop(task_id: str, seed: int, zoo_dir: Path = ZOO_DIR) -> dict:
    """Ask a training member to stop at its next checkpoint, keeping what a resume needs (a SAC
    member also writes its replay buffer, so that it resumes without refilling). Returns the
    member's manifest entry."""
    spec, base, member = _unfinished_member(task_id, seed, zoo_dir, "stop", "is complete; there is nothing to stop")
    _member_files(base, seed)[2].touch()
    return member
