"""One import namespace: the wheel installs only `o3bench` (the rooms as o3bench.tasks, ...), no code
imports a room by its bare name, and `import o3bench` offers the public API without loading torch."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOMS = ("tasks", "algorithms", "bench", "leaderboard")


def _python_files() -> list[Path]:
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "*.py"], cwd=REPO,
                           capture_output=True, text=True, check=True)
    return [REPO / p for p in files.stdout.split() if (REPO / p).is_file()]


def bare_room_imports(path: Path) -> list[str]:
    """`import tasks`, `from bench.cli import x`, ...: imports of a room outside the o3bench namespace."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [f"import {a.name}" for a in node.names if a.name.split(".")[0] in ROOMS]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.split(".")[0] in ROOMS:
                found.append(f"from {node.module} import ...")
    return found


def test_no_code_imports_a_room_by_its_bare_name():
    offenders = {str(p.relative_to(REPO)): bare for p in _python_files() if (bare := bare_room_imports(p))}
    assert not offenders, f"import these as o3bench.<room>: {offenders}"


def test_the_scan_finds_a_bare_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\nfrom o3bench.tasks import zoo\nimport bench.cli as c\nfrom tasks.spec import closest\n")
    assert bare_room_imports(f) == ["import bench.cli", "from tasks.spec import ..."]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """o3bench's wheel, built (no network, this venv's setuptools) from a copy of the tracked files
    outside the zoo, so the build leaves nothing in the repository."""
    src = tmp_path_factory.mktemp("src")
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout.split()
    for rel in files:
        if rel.startswith("tasks/zoo/") and not rel.endswith(".py"):
            continue
        target = src / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if (REPO / rel).is_symlink():
            target.symlink_to((REPO / rel).readlink())
        else:
            shutil.copy2(REPO / rel, target)
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", str(src),
                    "-w", str(out)], check=True, capture_output=True)
    (whl,) = out.glob("o3bench-*.whl")
    return whl


def test_the_wheel_installs_only_the_o3bench_import_name(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"o3bench"}
    for room in ROOMS:
        assert f"o3bench/{room}/__init__.py" in names
    assert "o3bench/testing.py" in names and "o3bench/bench/suites/quick.toml" in names
    assert any(n.startswith("o3bench/tasks/bullet/assets/") for n in names)
    assert "o3bench/tasks/zoo_data.py" in names


def test_the_wheel_carries_no_zoo_weights(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert not [n for n in names if n.endswith((".npz", "manifest.json", "sha256.json"))]
    assert "o3bench/tasks/zoo/policy.py" in names  # the zoo's code ships; its weights do not
    assert wheel.stat().st_size < 5_000_000


def test_import_o3bench_offers_the_api_without_loading_torch():
    code = ("import sys, o3bench; assert 'torch' not in sys.modules, 'import o3bench loaded torch'; "
            "print(sorted(o3bench.__all__)); print(o3bench.task('BallRun').suite, 'BallRun' in o3bench.task_ids()); "
            "print(o3bench.get('bc_all').__name__, 'o3srl' in o3bench.algorithm_names())")
    out = subprocess.run([sys.executable, "-c", code], cwd="/", capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "'run_suite'" in lines[0] and "'read_store'" in lines[0] and "'make'" in lines[0]
    assert lines[1:] == ["bullet True", "BCAll True"]


def test_read_store_reads_the_committed_quick_store(tmp_path):
    import o3bench

    store = tmp_path / "quick.sqlite"
    shutil.copy(REPO / "docs" / "results" / "quick.sqlite", store)
    records = o3bench.read_store(str(store))
    assert records and {r["task"] for r in records} == {"BallRun", "BallCircle"}
    assert all(r["status"] == "ok" for r in records)
