"""Where the behaviour zoo's weights come from at run time: data packages, one per task suite.

The policy weights are not in o3bench's code wheel (a package index takes at most 100 MB a file,
and the zoo is 116 MB). They install as three data packages, ``o3bench-zoo-bullet``,
``o3bench-zoo-velocity`` and ``o3bench-zoo-circle`` (import names ``o3bench_zoo_<suite>``), built
from ``tasks/zoo/packages/<suite>/``, whose task folders are links to the committed
``tasks/zoo/<Task>/``: the repository keeps one copy of the weights, and training (``o3bench zoo
train``) still writes there.

Each data package records, per task, the sha256 of its manifest and checkpoints
(``sha256.json``); the dataset builder reads a task's zoo only after its files hash to that value,
so a package from another zoo, or files changed behind it, never build a dataset silently.
``O3BENCH_ZOO_DIR`` points the builder at another zoo folder instead (no hash check: a zoo being
trained).

    python -m o3bench.tasks.zoo_data             # each suite's package: installed?, hashes current?
    python -m o3bench.tasks.zoo_data --update    # rewrite sha256.json from tasks/zoo/ (after training)
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import os
import sys
from pathlib import Path

from o3bench import tasks
from o3bench.tasks.zoo import MANIFEST, ZOO_DIR

FORMAT = 1  # the layout of a data package this code reads (task folders + sha256.json)
SUITES = ("bullet", "velocity", "circle")
PACKAGES_DIR = ZOO_DIR / "packages"
HASHES = "sha256.json"
ENV_OVERRIDE = "O3BENCH_ZOO_DIR"


class ZooNotInstalled(FileNotFoundError):
    """The data package that holds a task's zoo is not installed."""


class ZooIntegrityError(ValueError):
    """A task's zoo files do not hash to the value their data package records."""


def module_name(suite: str) -> str:
    return f"o3bench_zoo_{suite}"


def dist_name(suite: str) -> str:
    return f"o3bench-zoo-{suite}"


def install_hint(suite: str) -> str:
    return (f"pip install ./tasks/zoo/packages/{suite} (from an o3bench checkout; `make install` installs all three), "
            f"or pip install {dist_name(suite)}")


def task_hash(task_dir: Path) -> str:
    """sha256 over a task's manifest and every checkpoint it lists, in the manifest's order."""
    task_dir = Path(task_dir)
    manifest_bytes = (task_dir / MANIFEST).read_bytes()
    h = hashlib.sha256()
    h.update(manifest_bytes)
    for c in json.loads(manifest_bytes)["checkpoints"]:
        h.update(c["file"].encode())
        h.update(hashlib.sha256((task_dir / c["file"]).read_bytes()).digest())
    return h.hexdigest()


def suite_tasks(suite: str) -> list[str]:
    """The tasks of a suite that have a committed zoo."""
    return [s.id for s in tasks.all_specs() if s.suite == suite and (ZOO_DIR / s.id / MANIFEST).exists()]


_verified: dict[tuple[str, str], str] = {}  # (package folder, task) -> hash already checked in this process


def installed_zoo_dir(task_id: str) -> Path:
    """The folder of the installed data package that holds ``task_id``'s zoo, its files checked."""
    spec = tasks.get(task_id)
    try:
        package = importlib.import_module(module_name(spec.suite))
    except ImportError as exc:
        raise ZooNotInstalled(f"the behaviour zoo of {spec.id} ({spec.suite} suite) is not installed "
                              f"({exc}): {install_hint(spec.suite)}") from None
    if getattr(package, "FORMAT", None) != FORMAT:
        raise ZooIntegrityError(f"{dist_name(spec.suite)} is data format {getattr(package, 'FORMAT', None)}, this "
                                f"o3bench reads format {FORMAT}: {install_hint(spec.suite)}")
    root = Path(package.__file__).parent
    recorded = package.SHA256.get(spec.id)
    if recorded is None:
        raise ZooNotInstalled(f"{dist_name(spec.suite)} holds no zoo for {spec.id} (it has "
                              f"{', '.join(sorted(package.SHA256)) or 'none'}): {install_hint(spec.suite)}")
    key = (str(root), spec.id)
    if _verified.get(key) != recorded:
        actual = task_hash(root / spec.id)
        if actual != recorded:
            raise ZooIntegrityError(
                f"the zoo files of {spec.id} in {root / spec.id} hash to {actual[:12]}…, but {dist_name(spec.suite)} "
                f"records {recorded[:12]}…: reinstall it ({install_hint(spec.suite)}), or, after training that zoo, "
                f"record the new files with `python -m o3bench.tasks.zoo_data --update`")
        _verified[key] = recorded
    return root


def zoo_dir(task_id: str) -> Path:
    """Where the builder reads ``task_id``'s zoo: ``$O3BENCH_ZOO_DIR`` if set, else its data package."""
    override = os.environ.get(ENV_OVERRIDE)
    if override:
        return Path(override)
    return installed_zoo_dir(task_id)


def source_hashes(suite: str) -> dict[str, str]:
    """Each task's hash as the repository's ``tasks/zoo/`` holds it."""
    return {t: task_hash(ZOO_DIR / t) for t in suite_tasks(suite)}


def recorded_hashes(suite: str) -> dict[str, str]:
    path = PACKAGES_DIR / suite / module_name(suite) / HASHES
    return json.loads(path.read_text()) if path.exists() else {}


def update(suite: str) -> dict[str, str]:
    """Record the source tree's hashes in the suite's package and link every task folder."""
    pkg = PACKAGES_DIR / suite / module_name(suite)
    hashes = source_hashes(suite)
    for t in hashes:
        link = pkg / t
        if not link.is_symlink():
            link.symlink_to(Path("..", "..", "..", t))
    (pkg / HASHES).write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
    return hashes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m o3bench.tasks.zoo_data", description=__doc__.split("\n\n")[0])
    ap.add_argument("--update", action="store_true", help="rewrite each package's sha256.json from tasks/zoo/")
    args = ap.parse_args(argv)
    stale = 0
    for suite in SUITES:
        if args.update:
            update(suite)
        current, recorded = source_hashes(suite), recorded_hashes(suite)
        state = "current" if current == recorded else "STALE (run with --update)"
        stale += current != recorded
        try:
            importlib.import_module(module_name(suite))
            installed = "installed"
        except ImportError:
            installed = "not installed"
        print(f"{dist_name(suite)}: {len(current)} tasks, hashes {state}, {installed}")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
