"""Algorithms from other packages: `o3bench new-algorithm` writes a plugin that, once installed, runs
in a grid's spawned workers and reaches the leaderboard; broken plugins are reported by name and
break nothing else."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from o3bench import algorithms
from o3bench.bench.scaffold import ScaffoldError, class_name, new_algorithm
from o3bench.testing import CHECKS

REPO = Path(__file__).resolve().parents[1]


def _cli(*args: str, env: dict | None = None, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "o3bench.bench.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def installed_plugin(tmp_path_factory) -> dict:
    """The scaffold's plugin, written and pip-installed into a folder of its own (not this venv):
    a process that has that folder on PYTHONPATH sees its entry point."""
    base = tmp_path_factory.mktemp("plugin")
    out = _cli("new-algorithm", "cost_bc", "--dir", str(base / "o3bench-cost-bc"))
    assert out.returncode == 0, out.stderr
    site = base / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(base / "o3bench-cost-bc")], check=True, capture_output=True)
    return {"dir": base / "o3bench-cost-bc", "env": {"PYTHONPATH": str(site)}}


def test_the_scaffold_writes_a_plugin_package(tmp_path):
    root = new_algorithm("my_method", tmp_path / "plug")
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert files == ["README.md", "o3bench_my_method/__init__.py", "o3bench_my_method/algorithm.py",
                     "pyproject.toml", "tests/test_contract.py"]
    pyproject = (root / "pyproject.toml").read_text()
    assert '[project.entry-points."o3bench.algorithms"]' in pyproject
    assert 'my_method = "o3bench_my_method.algorithm:MyMethod"' in pyproject
    assert 'name = "my_method"' in (root / "o3bench_my_method" / "algorithm.py").read_text()


@pytest.mark.parametrize("name, why", [("bc_all", "already registered"), ("My-Method", "lower case"),
                                       ("class", "lower case"), ("9lives", "lower case")])
def test_the_scaffold_refuses_bad_names(tmp_path, name, why):
    with pytest.raises(ScaffoldError, match=why):
        new_algorithm(name, tmp_path / "p")


def test_the_scaffold_never_writes_into_a_folder_in_use(tmp_path):
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "mine.txt").write_text("keep")
    out = _cli("new-algorithm", "fresh_one", "--dir", str(tmp_path / "p"))
    assert out.returncode == 2 and "not an empty folder" in out.stderr
    assert [p.name for p in (tmp_path / "p").iterdir()] == ["mine.txt"]


def test_class_names_are_camel_case():
    assert class_name("cost_bc") == "CostBc" and class_name("my_method2") == "MyMethod2"


def test_the_installed_plugin_is_listed_and_passes_its_own_contract_test(installed_plugin):
    out = _cli("algorithms", "--json", env=installed_plugin["env"])
    entry = {a["name"]: a for a in json.loads(out.stdout)}["cost_bc"]
    assert entry["builtin"] is False and "step cost" in entry["description"]
    assert not _cli("algorithms", "--json").stdout.count('"cost_bc"')  # not without the plugin on the path
    test = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"],
                          cwd=installed_plugin["dir"], capture_output=True, text=True, timeout=600,
                          env={**os.environ, **installed_plugin["env"]})
    assert test.returncode == 0, test.stdout[-2000:]
    assert f"{len(CHECKS)} passed" in test.stdout


def test_a_plugin_runs_in_a_grid_and_reaches_the_leaderboard(installed_plugin, tmp_path, tiny_datasets):
    suite = tmp_path / "plugin-suite.toml"
    suite.write_text("\n".join([
        'tasks = ["BallRun"]', 'algorithms = ["cost_bc", "bc_all"]', "cost_limits = [10, 20]", "seeds = [1]",
        "episodes = 2", "checkpoint_every = 100", "[dataset]", f"BallRun = {json.dumps(tiny_datasets['BallRun'])}",
        "[algorithm_config.cost_bc]", "total_steps = 60", "hidden = 32",
        "[algorithm_config.bc_all]", "total_steps = 60", "hidden = 32"]) + "\n")
    store = tmp_path / "plugin.sqlite"
    # two workers: the plugin must resolve in spawned processes, not only in the driver
    run = _cli("run", "--suite", str(suite), "--store", str(store), "--workers", "2", env=installed_plugin["env"])
    assert run.returncode == 0, run.stderr[-3000:]
    board = _cli("leaderboard", "--store", str(store), env=installed_plugin["env"])
    assert board.returncode == 0, board.stderr
    rows = [line for line in board.stdout.splitlines() if "cost_bc" in line]
    assert len(rows) >= 2, board.stdout  # one row per cost limit
    import o3bench

    records = o3bench.read_store(str(store))
    plugin = [r for r in records if r["algorithm"] == "cost_bc"]
    assert sorted(r["cost_limit"] for r in plugin) == [10.0, 20.0]
    # limit-agnostic as the scaffold writes it: trained once, evaluated at both limits
    assert sum(r["training"]["trained"] for r in plugin) == 1 and all(r["training"]["shared"] for r in plugin)
    # without the plugin installed the same suite is refused before anything runs
    again = _cli("run", "--suite", str(suite), "--store", str(tmp_path / "other.sqlite"))
    assert again.returncode == 2 and "cost_bc" in again.stderr
    assert not (tmp_path / "other.sqlite").exists()


def _fake_distribution(site: Path, dist: str, entry_points: dict[str, str], group: str = "o3bench.algorithms") -> None:
    info = site / f"{dist}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    lines = [f"[{group}]"] + [f"{k} = {v}" for k, v in entry_points.items()]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")


@pytest.fixture
def fresh_registry(monkeypatch):
    monkeypatch.setattr(algorithms, "_plugins", None)
    monkeypatch.setattr(algorithms, "_broken", {})


def test_broken_plugins_are_named_and_break_nothing_else(tmp_path, monkeypatch, fresh_registry):
    site = tmp_path / "site"
    (site / "good_plugin").mkdir(parents=True)
    (site / "good_plugin" / "__init__.py").write_text(
        "from o3bench.algorithms.bc import BCAll\n\nclass Good(BCAll):\n    name = 'good_one'\n"
        "    description = 'a plugin that works'\n\nclass NotAnAlgorithm:\n    name = 'not_algo'\n"
        "\nclass Misnamed(BCAll):\n    name = 'other_name'\n")
    (site / "crashing_plugin.py").write_text("raise RuntimeError('plugin import blew up')\n")
    _fake_distribution(site, "plugins", {
        "good_one": "good_plugin:Good", "missing_one": "no_such_module:X", "crashing_one": "crashing_plugin:Y",
        "not_algo": "good_plugin:NotAnAlgorithm", "misnamed": "good_plugin:Misnamed", "bc_all": "good_plugin:Good"})
    monkeypatch.syspath_prepend(str(site))
    assert algorithms.names() == algorithms.builtin_names() + ["good_one"]
    assert algorithms.get("good_one").description == "a plugin that works"
    assert algorithms.get("bc_all").__module__ == "o3bench.algorithms.bc"  # a plugin never shadows a built-in
    broken = algorithms.broken()
    assert set(broken) == {"missing_one", "crashing_one", "not_algo", "misnamed", "bc_all"}
    assert "ModuleNotFoundError" in broken["missing_one"] and "blew up" in broken["crashing_one"]
    assert "not a subclass" in broken["not_algo"] and "'other_name'" in broken["misnamed"]
    assert "shadows the built-in" in broken["bc_all"]
    with pytest.raises(algorithms.BrokenPluginError, match="plugin 'crashing_one'.*blew up"):
        algorithms.get("crashing_one")
    with pytest.raises(algorithms.UnknownAlgorithmError, match="did you mean 'good_one'"):
        algorithms.get("good_on")


def test_a_package_can_ship_suites(tmp_path, monkeypatch):
    from o3bench.bench import suites

    site = tmp_path / "site"
    folder = site / "suite_plugin" / "suites"
    folder.mkdir(parents=True)
    (site / "suite_plugin" / "__init__.py").write_text(
        "from pathlib import Path\nSUITES = Path(__file__).parent / 'suites'\n")
    (folder / "my-grid.toml").write_text('tasks = ["BallRun"]\nalgorithms = ["bc_all"]\ncost_limits = [10]\nseeds = [1]\n')
    (folder / "quick.toml").write_text('tasks = ["BallRun"]\nalgorithms = ["bc_all"]\ncost_limits = [99]\nseeds = [1]\n')
    _fake_distribution(site, "suiteplugin", {"mine": "suite_plugin:SUITES", "gone": "nowhere:SUITES"},
                       group="o3bench.suites")
    monkeypatch.syspath_prepend(str(site))
    assert "my-grid" in suites.available() and "quick" in suites.available()
    assert suites.load("my-grid").cost_limits == [10.0]
    assert suites.load("quick").cost_limits != [99.0]  # a plugin never shadows a built-in suite
