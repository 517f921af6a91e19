"""The behaviour zoo as data packages: one per suite, each under a package index's 100 MB, every
task's files hash-checked before the builder reads them, and a missing package gives the install
hint instead of a traceback."""

from __future__ import annotations

import importlib
import json
import shutil
import sys
from pathlib import Path

import pytest

from o3bench import tasks
from o3bench.bench import cli
from o3bench.tasks import zoo, zoo_data

PYPI_FILE_LIMIT = 100 * 10**6


def test_every_committed_zoo_is_in_its_suites_package_with_a_current_hash():
    committed = {p.name for p in zoo.ZOO_DIR.iterdir() if (p / zoo.MANIFEST).exists()}
    packaged = {}
    for suite in zoo_data.SUITES:
        recorded = zoo_data.recorded_hashes(suite)
        assert recorded == zoo_data.source_hashes(suite), (
            f"{suite}: sha256.json is stale; run `python -m o3bench.tasks.zoo_data --update`")
        for task in recorded:
            assert tasks.get(task).suite == suite
            link = zoo_data.PACKAGES_DIR / suite / zoo_data.module_name(suite) / task
            assert link.is_symlink() and link.resolve() == (zoo.ZOO_DIR / task).resolve()
            packaged[task] = suite
    assert set(packaged) == committed


@pytest.mark.parametrize("suite", zoo_data.SUITES)
def test_each_data_package_fits_a_package_index(suite):
    pkg = zoo_data.PACKAGES_DIR / suite / zoo_data.module_name(suite)
    size = sum(f.stat().st_size for t in zoo_data.recorded_hashes(suite) for f in (pkg / t).iterdir()
               if f.name == zoo.MANIFEST or f.suffix == ".npz")
    assert size < PYPI_FILE_LIMIT * 0.95, f"{suite}: {size / 1e6:.1f} MB of weights, uncompressed"


def test_the_hash_covers_the_manifest_and_every_checkpoint(tmp_path):
    task_dir = tmp_path / "BallRun"
    shutil.copytree(zoo.ZOO_DIR / "BallRun", task_dir)
    before = zoo_data.task_hash(task_dir)
    assert before == zoo_data.recorded_hashes("bullet")["BallRun"]
    first = json.loads((task_dir / zoo.MANIFEST).read_text())["checkpoints"][-1]["file"]
    data = bytearray((task_dir / first).read_bytes())
    data[len(data) // 2] ^= 1
    (task_dir / first).write_bytes(bytes(data))
    assert zoo_data.task_hash(task_dir) != before
    shutil.copy(zoo.ZOO_DIR / "BallRun" / first, task_dir / first)
    (task_dir / zoo.MANIFEST).write_text((task_dir / zoo.MANIFEST).read_text() + " ")
    assert zoo_data.task_hash(task_dir) != before


@pytest.fixture
def fake_bullet_package(tmp_path, monkeypatch):
    """A copy of the bullet data package (BallRun only) on sys.path in place of the installed one."""
    pkg = tmp_path / "site" / "o3bench_zoo_bullet"
    pkg.mkdir(parents=True)
    shutil.copytree(zoo.ZOO_DIR / "BallRun", pkg / "BallRun")
    (pkg / "sha256.json").write_text(json.dumps({"BallRun": zoo_data.task_hash(pkg / "BallRun")}))
    src = zoo_data.PACKAGES_DIR / "bullet" / "o3bench_zoo_bullet" / "__init__.py"
    shutil.copy(src, pkg / "__init__.py")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    monkeypatch.delitem(sys.modules, "o3bench_zoo_bullet", raising=False)
    monkeypatch.setattr(zoo_data, "_verified", {})
    monkeypatch.delenv(zoo_data.ENV_OVERRIDE, raising=False)
    importlib.invalidate_caches()
    yield pkg
    sys.modules.pop("o3bench_zoo_bullet", None)


def test_the_installed_package_is_where_the_builder_reads(fake_bullet_package):
    assert zoo_data.zoo_dir("BallRun") == fake_bullet_package
    assert len(zoo.load_zoo("BallRun", zoo_data.zoo_dir("BallRun"))) == 40


def test_files_changed_behind_the_package_are_refused(fake_bullet_package):
    ckpt = next(fake_bullet_package.glob("BallRun/*.npz"))
    ckpt.write_bytes(ckpt.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(zoo_data.ZooIntegrityError, match="reinstall"):
        zoo_data.zoo_dir("BallRun")


def test_a_package_without_the_task_names_what_it_has(fake_bullet_package):
    with pytest.raises(zoo_data.ZooNotInstalled, match="holds no zoo for BallCircle.*BallRun"):
        zoo_data.zoo_dir("BallCircle")


def test_a_package_of_another_format_is_refused(fake_bullet_package):
    init = fake_bullet_package / "__init__.py"
    init.write_text(init.read_text().replace("FORMAT = 1", "FORMAT = 2"))
    with pytest.raises(zoo_data.ZooIntegrityError, match="data format 2"):
        zoo_data.zoo_dir("BallRun")


def test_the_override_points_the_builder_elsewhere(monkeypatch, tmp_path):
    monkeypatch.setenv(zoo_data.ENV_OVERRIDE, str(tmp_path))
    assert zoo_data.zoo_dir("HopperVelocity") == tmp_path


def test_a_missing_zoo_package_gives_the_install_hint_not_a_traceback(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "o3bench_zoo_bullet", None)  # its import fails
    monkeypatch.delenv(zoo_data.ENV_OVERRIDE, raising=False)
    with pytest.raises(zoo_data.ZooNotInstalled, match=r"pip install \./tasks/zoo/packages/bullet"):
        zoo_data.zoo_dir("BallRun")
    assert cli.main(["data", "build", "BallRun", "--out", str(tmp_path / "x.hdf5")]) == 2
    err = capsys.readouterr().err
    assert "not installed" in err and "o3bench-zoo-bullet" in err and "Traceback" not in err
    assert not (tmp_path / "x.hdf5").exists()
