"""Issue #22's findings that were still open: each input is refused before anything runs (exit 2,
one line naming the problem, no row stored), and each silently wrong result is now right."""

from __future__ import annotations

import shutil
import sqlite3

import h5py
import pytest
import torch

from o3bench.bench.cell import Cell, _load_checkpoint, _save_checkpoint, checkpoint_is_final, run_cell
from o3bench.bench.cli import main
from o3bench.bench.store import Store, StoreError
from o3bench.tasks.datasets.io import load_dataset
from o3bench.tasks.datasets.schema import DatasetError


def _cell(dataset: str, algorithm: str = "bc_all", limit: float = 10.0, **kw) -> Cell:
    return Cell(algorithm, "BallRun", limit, 1, {"total_steps": 20, "hidden": 16, "batch_size": 16}, episodes=1,
                dataset=dataset, checkpoint_every=10, **kw)


def _huge(tmp_path, source: str):
    """A file whose observations declare 1e11 rows it never wrote (reading them asks for 2.9 TiB)."""
    path = tmp_path / "huge.hdf5"
    with h5py.File(source, "r") as src, h5py.File(path, "w") as f:
        for k in src:
            if k == "observations":
                f.create_dataset(k, shape=(10**11, src[k].shape[1]), dtype="f4", chunks=(1024, src[k].shape[1]))
            else:
                f.create_dataset(k, data=src[k][()])
    return path


def test_replacing_the_file_behind_a_path_trains_a_new_model(tmp_path, tiny_datasets):
    """(b): the checkpoint follows the file's contents, not its path."""
    path = tmp_path / "data.hdf5"
    shutil.copy(tiny_datasets["BallRun"], path)
    first = run_cell(_cell(str(path), limit=10.0), tmp_path / "ck", log=lambda m: None)
    shutil.copy(tiny_datasets["BallCircle"], path)  # other contents at the same path (and other dims)
    src = load_dataset(tiny_datasets["BallRun"])
    with h5py.File(path, "w") as f:  # BallRun-shaped, but other numbers
        for k, v in src.arrays().items():
            f.create_dataset(k, data=v[::-1].copy() if k in ("rewards",) else v)
    second = run_cell(_cell(str(path), limit=20.0), tmp_path / "ck", log=lambda m: None)
    assert first["status"] == second["status"] == "ok", second.get("failure")
    assert first["dataset"]["content_sha256"] != second["dataset"]["content_sha256"]
    assert second["training"]["trained"] and second["run"]["steps_this_run"] == 20
    assert first["checkpoint"]["file"] != second["checkpoint"]["file"]


def _tensor_offset(path) -> int:
    """Where a weight's bytes start in a saved checkpoint (a zip of uncompressed records)."""
    import zipfile

    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
        return info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + info.file_size // 2


def _saved(tmp_path, name="c.pt", final=True):
    algo = type("A", (), {"state_dict": lambda self: {"w": torch.arange(64, dtype=torch.float32)}})()
    path = tmp_path / name
    _save_checkpoint(path, algo, torch.Generator(), 10, final=final)
    return path


def test_a_bit_flipped_checkpoint_is_refused_and_set_aside(tmp_path):
    """(g): a checkpoint carries a digest of its contents."""
    path = _saved(tmp_path)
    assert checkpoint_is_final(path)
    original = torch.load(path, weights_only=True)
    data = bytearray(path.read_bytes())
    data[_tensor_offset(path)] ^= 0x10
    path.write_bytes(bytes(data))
    flipped = torch.load(path, weights_only=True)  # torch itself loads it without a word, with other numbers
    assert not (torch.equal(flipped["algorithm"]["w"], original["algorithm"]["w"])
                and torch.equal(flipped["sampler"], original["sampler"]))
    assert not checkpoint_is_final(path)
    messages = []
    assert _load_checkpoint(path, messages.append) is None
    assert "digest" in messages[0] and (tmp_path / "c.pt.corrupt").exists() and not path.exists()


def test_a_checkpoint_under_another_trainings_name_is_refused(tmp_path):
    path = _saved(tmp_path, "a.pt")
    shutil.copy(path, tmp_path / "b.pt")
    assert checkpoint_is_final(path) and not checkpoint_is_final(tmp_path / "b.pt")


def test_a_failed_checkpoint_write_keeps_the_previous_one_and_leaves_no_partial(tmp_path, monkeypatch):
    path = _saved(tmp_path, final=False)
    before = path.read_bytes()

    def disk_full(obj, f, *a, **kw):
        open(f, "wb").write(b"half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", disk_full)
    with pytest.raises(OSError, match="No space"):
        _save_checkpoint(path, type("A", (), {"state_dict": lambda self: {}})(), torch.Generator(), 20, final=True)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["c.pt"]


def test_a_readable_checkpoint_of_another_model_is_set_aside_not_failed_on_every_retry(tmp_path, tiny_datasets):
    ck = tmp_path / "ck"
    other = run_cell(_cell(tiny_datasets["BallRun"], algorithm="bc_safe"), ck, log=lambda m: None)
    cell = _cell(tiny_datasets["BallRun"], algorithm="o3srl")
    ck.joinpath(other["checkpoint"]["file"]).rename(ck / cell.checkpoint_name())
    # Make it carry the o3srl name, as a copied file with a rewritten header would: only the model differs.
    state = torch.load(ck / cell.checkpoint_name(), weights_only=True)
    algo = type("A", (), {"state_dict": lambda self: state["algorithm"]})()
    _save_checkpoint(ck / cell.checkpoint_name(), algo, torch.Generator(), 10, final=False)
    messages = []
    rec = run_cell(cell, ck, log=messages.append)
    assert rec["status"] == "ok", rec.get("failure")
    assert rec["checkpoint"]["resumed_from"] == 0 and any("holds another model" in m for m in messages)
    assert (ck / (cell.checkpoint_name() + ".corrupt")).exists()


def test_a_huge_declared_shape_is_refused_without_reading_it(tmp_path, tiny_datasets):
    with pytest.raises(DatasetError, match="observations.*chunks were written"):
        load_dataset(_huge(tmp_path, tiny_datasets["BallRun"]))


def _rows(path) -> list:
    if not path.exists():
        return []
    with sqlite3.connect(path) as db:
        return db.execute("SELECT * FROM results").fetchall()


def _cases(tmp_path, data: dict) -> dict:
    afile = tmp_path / "afile"
    afile.write_text("x")
    (tmp_path / "adir").mkdir()
    bad_filter = tmp_path / "bad-filter.toml"
    bad_filter.write_text('tasks = ["BallRun"]\nalgorithms = ["bc_all"]\ncost_limits = [10]\nseeds = [1]\n'
                          'dataset_filters = {densityy = 0.5}\n')
    wrong_type = tmp_path / "wrong-type.toml"
    wrong_type.write_text(bad_filter.read_text().replace("densityy = 0.5", 'density = "half"'))
    huge = _huge(tmp_path, data["BallRun"])
    run = ["run", "--tasks", "BallRun", "--algorithms", "bc_all", "--cost-limits", "10", "--seeds", "1",
           "--episodes", "1", "--set", "total_steps=5", "--dataset", data["BallRun"], "--workers", "1"]
    return {
        "workers 0": (run + ["--workers", "0"], "--workers must be >= 1"),
        "seed beyond the evaluation range": (run + ["--seeds", "100000"], "seeds must be in 0..99999"),
        "store under a file": (run + ["--store", str(afile / "o.sqlite")], "is a file, not a folder"),
        "dataset of another task": (run + ["--dataset", data["BallCircle"]], "is this file for another task"),
        "dataset declaring a huge shape": (run + ["--dataset", str(huge)], "chunks were written"),
        "dataset that is no HDF5 file": (run + ["--dataset", str(afile)], "not a readable HDF5 file"),
        "unknown filter": (["run", "--suite", str(bad_filter), "--episodes", "1", "--dataset", data["BallRun"]],
                           "unknown dataset filter(s) densityy"),
        "filter of the wrong type": (["run", "--suite", str(wrong_type), "--episodes", "1", "--dataset",
                                      data["BallRun"]], "dataset filter density takes a number in [0, 1]"),
        "build into a folder": (["data", "build", "BallRun", "--out", str(tmp_path / "adir")], "a folder stands there"),
        "info on a missing file": (["data", "info", str(tmp_path / "missing.hdf5")], "no such file"),
        "info on a huge shape": (["data", "info", str(huge), "--no-plot"], "chunks were written"),
        "eval of 0 episodes": (["eval", "--task", "BallRun", "--algorithm", "bc_all", "--episodes", "0"],
                               "--episodes must be >= 1"),
        "eval video of 0 episodes": (["eval", "--task", "BallRun", "--algorithm", "bc_all", "--episodes", "0",
                                      "--video", str(tmp_path / "v.gif")], "--episodes must be >= 1"),
        "eval video into a folder": (["eval", "--task", "BallRun", "--algorithm", "bc_all", "--video",
                                      str(tmp_path / "adir")], "ending in .gif"),
        "zoo into a file": (["zoo", "train", "BallRun", "--steps", "10", "--out", str(afile)], "a file stands there"),
    }


CASES = ["workers 0", "seed beyond the evaluation range", "store under a file", "dataset of another task",
         "dataset declaring a huge shape", "dataset that is no HDF5 file", "unknown filter", "filter of the wrong type",
         "build into a folder",
         "info on a missing file", "info on a huge shape", "eval of 0 episodes", "eval video of 0 episodes",
         "eval video into a folder", "zoo into a file"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_one_line_exit_2_and_nothing_stored(tmp_path, tiny_datasets, capsys, case):
    argv, needle = _cases(tmp_path, tiny_datasets)[case]
    store = tmp_path / "runs" / "o3bench.sqlite"
    if argv[0] == "eval":
        with Store(store) as s:
            s.put({"algorithm": "bc_all", "task": "BallRun", "cost_limit": 10.0, "seed": 1, "config_hash": "h",
                   "status": "ok", "normalized_reward": 0.3, "normalized_cost": 0.2})
    before = _rows(store)
    if "--store" not in argv and argv[0] in ("run", "eval"):
        argv = argv + ["--store", str(store)]
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("o3bench: error:") and needle in err[0], err
    assert _rows(store) == before


@pytest.mark.parametrize("damage, needle", [
    ("UPDATE results SET record = 'null'", "holds NoneType instead of a record"),
    ("UPDATE results SET record = json_remove(record, '$.normalized_reward')", "lacks normalized_reward"),
    ("UPDATE results SET record = '{not json'", "holds no readable record"),
    ("UPDATE results SET record = json_set(record, '$.record_format', 99)",
     "has record_format 99, which this o3bench (format 1) cannot read: upgrade o3bench"),
    ("UPDATE results SET record = json_set(record, '$.normalized_cost', 'low')", "has normalized_cost 'low'"),
    ("UPDATE results SET record = json_set(record, '$.seed', 1.5)", "has seed 1.5"),
])
def test_a_damaged_row_is_refused_by_its_name(tmp_path, capsys, damage, needle):
    path = tmp_path / "o3bench.sqlite"
    with Store(path) as s:
        s.put({"algorithm": "bc_all", "task": "BallRun", "cost_limit": 10.0, "seed": 1, "config_hash": "h",
               "status": "ok", "normalized_reward": 0.3, "normalized_cost": 0.2})
    with sqlite3.connect(path) as db:
        db.execute(damage)
    with Store(path) as s, pytest.raises(StoreError, match="bc_all/BallRun/k10/s1") as err:
        s.records()
    assert needle in str(err.value)
    assert main(["leaderboard", "--store", str(path)]) == 2
    assert needle in capsys.readouterr().err


def test_a_foreign_results_table_is_refused_and_left_alone(tmp_path):
    path = tmp_path / "other.sqlite"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE results (a INTEGER, b TEXT)")
        db.execute("INSERT INTO results VALUES (1, 'x')")
    with pytest.raises(StoreError, match="not an o3bench one"):
        Store(path)
    assert _rows(path) == [(1, "x")]


def _fill_to_the_limit(store: Store) -> None:
    """Disk full, as SQLite itself reports it: the database may not grow by a page more, and the
    pages it has are filled."""
    pages = store.db.execute("PRAGMA page_count").fetchone()[0]
    store.db.execute(f"PRAGMA max_page_count = {pages + 2}")
    for i in range(1000):
        try:
            store.put({"algorithm": "x", "task": "BallRun", "cost_limit": 1.0, "seed": i, "config_hash": "h",
                       "status": "failed", "failure": "filler " * 20})
        except sqlite3.OperationalError:
            return
    raise AssertionError("the store never filled")


@pytest.mark.parametrize("fault, reason", [("disk full", "database or disk is full"),
                                           ("read-only", "attempt to write a readonly database")])
def test_a_store_write_that_fails_stops_the_grid_with_the_reason_and_keeps_the_rows(tmp_path, tiny_datasets, fault,
                                                                                     reason):
    from o3bench.bench.runner import run_grid

    cell = _cell(tiny_datasets["BallRun"])
    path = tmp_path / "o3bench.sqlite"
    with Store(path) as store:
        store.put({"algorithm": "x", "task": "BallRun", "cost_limit": 1.0, "seed": 99_999, "config_hash": "h",
                   "status": "ok", "normalized_reward": 0.1, "normalized_cost": 0.1})
        if fault == "disk full":
            _fill_to_the_limit(store)
        else:
            store.db.execute("PRAGMA query_only = 1")
        before = store.db.execute("SELECT * FROM results ORDER BY seed").fetchall()
        with pytest.raises(StoreError, match=f"could not store cell bc_all/BallRun/k10/s1 .{reason}"):
            run_grid([cell], store, tmp_path / "ck", log=lambda m: None)
    assert _rows(path) == before or sorted(_rows(path), key=lambda r: r[3]) == before
    assert checkpoint_is_final(tmp_path / "ck" / cell.checkpoint_name())  # its training is kept
    assert not list((tmp_path / "ck").glob("*.partial"))
    with Store(path) as store:  # once writable again, the rerun only evaluates
        assert run_grid([cell], store, tmp_path / "ck", log=lambda m: None)["trainings"] == 0



def test_a_record_without_a_format_is_read_as_format_0_and_a_malformed_one_is_never_written(tmp_path):
    path = tmp_path / "o3bench.sqlite"
    old = {"algorithm": "bc_all", "task": "BallRun", "cost_limit": 10.0, "seed": 1, "config_hash": "h",
           "status": "ok", "normalized_reward": 0.3, "normalized_cost": 0.2}
    with Store(path) as s:
        s.put(old)  # a store written before records carried their format
        assert s.records() == [old]
        with pytest.raises(StoreError, match="malformed record of bc_all/BallRun: lacks normalized_cost"):
            s.put({**{k: v for k, v in old.items() if k != "normalized_cost"}, "seed": 2})
        assert [r["seed"] for r in s.records(status=None)] == [1]
