"""Minari interchange (tasks/datasets/minari_io.py): exact round trips, the cost off-by-one, errors."""

from __future__ import annotations

import json
import os
import warnings

import h5py
import numpy as np
import pytest

minari = pytest.importorskip("minari", reason="minari is not installed (pip install 'o3bench[minari]')")
pytest.importorskip("minari.dataset._storages.hdf5_storage", reason="Minari's HDF5 backend needs h5py")

import gymnasium as gym  # noqa: E402
from minari.data_collector import EpisodeBuffer  # noqa: E402
from minari.storage.datasets_root_dir import get_dataset_path  # noqa: E402

from o3bench.bench import cli  # noqa: E402
from conftest import synthetic_data  # noqa: E402
from o3bench.tasks.datasets.io import load_dataset  # noqa: E402
from o3bench.tasks.datasets.minari_io import export_minari, import_minari  # noqa: E402
from o3bench.tasks.datasets.schema import KEYS, DatasetError  # noqa: E402


@pytest.fixture(autouse=True)
def minari_root(tmp_path, monkeypatch):
    """Every Minari dataset of a test goes to a fresh folder, never to ~/.minari."""
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def arrays(n=200, episode=50, seed=0) -> dict[str, np.ndarray]:
    """Synthetic DSRL arrays whose step costs all differ (row t costs 0.25 + 0.5 t), so a shift shows;
    episode 2 ends terminated, the others by timeout."""
    d = synthetic_data(n=n, episode=episode, seed=seed)
    out = {"observations": d.obs, "next_observations": d.next_obs, "actions": d.actions, "rewards": d.rewards,
           "costs": 0.25 + 0.5 * np.arange(n, dtype=np.float32), "terminals": d.terminals, "timeouts": d.timeouts}
    out = {k: np.array(v.numpy() if hasattr(v, "numpy") else v) for k, v in out.items()}  # torch -> numpy
    out["terminals"], out["timeouts"] = out["terminals"].astype(bool), out["timeouts"].astype(bool)
    end = 3 * episode - 1
    out["timeouts"][end], out["terminals"][end] = False, True
    return out


def assert_same(a: dict, b) -> None:
    for k in KEYS:
        got = getattr(b, k) if not isinstance(b, dict) else b[k]
        assert got.dtype == a[k].dtype, k
        assert got.shape == a[k].shape, k
        assert np.array_equal(got, a[k]), k


def write_native(dataset_id: str, episodes: list[dict]):
    """A Minari dataset laid out as DataCollector(record_infos=True) lays it (infos: the reset's first)."""
    obs_dim, act_dim = episodes[0]["observations"].shape[1], episodes[0]["actions"].shape[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return minari.create_dataset_from_buffers(
            dataset_id, [EpisodeBuffer(**ep) for ep in episodes],
            observation_space=gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32),
            action_space=gym.spaces.Box(-1, 1, (act_dim,), np.float32), data_format="hdf5")


def native_episode(n: int, rng, infos=None, terminated=False, truncated=True) -> dict:
    term, trunc = np.zeros(n, bool), np.zeros(n, bool)
    term[-1], trunc[-1] = terminated, truncated
    return {"observations": rng.normal(size=(n + 1, 3)).astype(np.float32),
            "actions": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
            "rewards": rng.normal(size=n).astype(np.float32), "terminations": term, "truncations": trunc,
            "infos": infos}


def test_round_trip_of_a_built_dataset_preserves_everything(tiny_datasets, tmp_path, minari_root):
    src = load_dataset(tiny_datasets["BallRun"])
    mds = export_minari(tiny_datasets["BallRun"], "o3bench/BallRun-tiny-v0")
    assert (minari_root / "o3bench" / "BallRun-tiny-v0" / "data" / "main_data.hdf5").exists()
    assert mds.total_steps == len(src) and mds.total_episodes == len(src.episode_ends)
    first = mds[0]
    n0 = int(src.episode_ends[0]) + 1
    assert len(first.rewards) == n0 and first.observations.shape == (n0 + 1, 7) and len(first.infos["cost"]) == n0 + 1
    meta = mds.storage.metadata
    prov = meta["o3bench"]
    assert prov["content_sha256"] == src.content_sha256()
    assert prov["attrs"]["o3bench_task"] == "BallRun" and prov["attrs"]["profile"] == "quick"
    assert mds.env_spec.id == "o3bench/BallRun-v0"
    assert mds.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    assert meta["ref_max_score"] == pytest.approx(1327.4455, rel=1e-6)
    rets, costs = src.episode_returns_costs()
    ep_meta = next(iter(mds.storage.get_episode_metadata([0])))
    assert ep_meta["rewards_sum"] == pytest.approx(rets[0]) and ep_meta["costs_sum"] == pytest.approx(costs[0])

    out = tmp_path / "back.hdf5"
    ds = import_minari("o3bench/BallRun-tiny-v0", out)
    assert_same(src.arrays(), ds)
    back = load_dataset(out, 7, 2)  # validates and checks the recorded sha256
    assert_same(src.arrays(), back)
    assert back.content_sha256() == src.content_sha256() == back.attrs["content_sha256"]
    for k in ("o3bench_task", "profile", "seed", "builder_version", "zoo", "n_traj"):
        assert back.attrs[k] == src.attrs[k], k
    assert back.attrs["minari_dataset_id"] == "o3bench/BallRun-tiny-v0"
    assert "minari_timeouts_added" not in back.attrs


def test_costs_sit_one_entry_after_the_reset_in_minari_infos():
    a = arrays()
    mds = export_minari(a, "syn/costs-v0")
    starts = [0, 50, 100, 150]
    for ep, s in zip(mds.iterate_episodes(), starts):
        c = ep.infos["cost"]
        assert len(c) == len(ep.rewards) + 1
        assert c[0] == 0.0  # the reset's entry
        assert np.array_equal(c[1:], a["costs"][s:s + 50])  # step t's cost at entry t + 1
        assert np.array_equal(ep.rewards, a["rewards"][s:s + 50])
        assert not np.array_equal(c[:-1], a["costs"][s:s + 50])  # reading it unshifted would be wrong
    ds = import_minari("syn/costs-v0")
    assert np.array_equal(ds.costs, a["costs"])
    assert_same(a, ds)
    assert np.array_equal(ds.episode_ends, [49, 99, 149, 199])
    assert ds.terminals[149] and not ds.timeouts[149] and ds.timeouts[199]


def test_import_reads_a_collector_style_dataset_with_the_reset_info_first():
    rng = np.random.default_rng(3)
    step_costs = [np.array([1.0, 0.0, 2.0, 3.0], np.float32), np.array([5.0, 6.0, 0.0], np.float32)]
    eps = [native_episode(len(c), rng, {"cost": np.concatenate([[7.0], c]).astype(np.float32)}, terminated=(i == 1),
                          truncated=(i == 0))
           for i, c in enumerate(step_costs)]
    write_native("native/collector-v1", eps)
    ds = import_minari("native/collector-v1")
    assert np.array_equal(ds.costs, np.concatenate(step_costs))  # the reset's 7.0 is dropped, nothing shifts
    assert np.array_equal(ds.observations, np.concatenate([e["observations"][:-1] for e in eps]))
    assert np.array_equal(ds.next_observations, np.concatenate([e["observations"][1:] for e in eps]))
    assert np.array_equal(ds.actions, np.concatenate([e["actions"] for e in eps]))
    assert np.array_equal(ds.rewards, np.concatenate([e["rewards"] for e in eps]))
    assert list(np.flatnonzero(ds.timeouts)) == [3] and list(np.flatnonzero(ds.terminals)) == [6]


def test_episode_ending_neither_terminated_nor_truncated_gets_a_timeout(tmp_path):
    rng = np.random.default_rng(4)
    eps = [native_episode(5, rng, {"cost": np.arange(6, dtype=np.float32)}, terminated=False, truncated=False),
           native_episode(4, rng, {"cost": np.arange(5, dtype=np.float32)}, terminated=True, truncated=False),
           native_episode(3, rng, {"cost": np.arange(4, dtype=np.float32)}, terminated=False, truncated=False)]
    write_native("native/open-v0", eps)
    ds = import_minari("native/open-v0", tmp_path / "open.hdf5")
    assert list(np.flatnonzero(ds.timeouts)) == [4, 11] and list(np.flatnonzero(ds.terminals)) == [8]
    assert ds.attrs["minari_timeouts_added"] == 2
    assert load_dataset(tmp_path / "open.hdf5").attrs["minari_timeouts_added"] == 2


def test_missing_cost_info_names_the_key_and_the_fix():
    rng = np.random.default_rng(5)
    write_native("native/nocost-v0", [native_episode(4, rng, None)])
    with pytest.raises(DatasetError, match=r"no 'cost' in its infos.*record_infos=True.*--cost-key"):
        import_minari("native/nocost-v0")
    write_native("native/othercost-v0", [native_episode(4, rng, {"costs": np.arange(5, dtype=np.float32)})])
    with pytest.raises(DatasetError, match=r"info keys: costs"):
        import_minari("native/othercost-v0")
    ds = import_minari("native/othercost-v0", cost_key="costs")
    assert np.array_equal(ds.costs, [1, 2, 3, 4])


def test_cost_info_with_one_entry_per_step_is_refused_not_guessed():
    rng = np.random.default_rng(6)
    write_native("native/short-v0", [native_episode(4, rng, {"cost": np.arange(4, dtype=np.float32)})])
    with pytest.raises(DatasetError, match=r"needs 5 entries \(entry t \+ 1 = the cost of step t\)"):
        import_minari("native/short-v0")


def test_export_refuses_what_minari_cannot_hold():
    a = arrays()
    a["next_observations"][10] += 1.0  # not the next row's observation, inside episode 0
    with pytest.raises(DatasetError, match=r"next_observations\[10\] differs from observations\[11\]"):
        export_minari(a, "syn/gap-v0")
    assert not get_dataset_path("syn/gap-v0").exists()
    with pytest.raises(DatasetError, match=r"malformed.*name-vN"):
        export_minari(arrays(), "no-version")


def test_existing_id_needs_overwrite():
    export_minari(arrays(seed=1), "syn/twice-v0")
    with pytest.raises(DatasetError, match="already exists.*overwrite"):
        export_minari(arrays(seed=2), "syn/twice-v0")
    export_minari(arrays(seed=2), "syn/twice-v0", overwrite=True)
    assert_same(arrays(seed=2), import_minari("syn/twice-v0"))


def test_changed_dataset_fails_the_sha256_check(minari_root):
    a = arrays()
    export_minari(a, "syn/tampered-v0")
    with h5py.File(minari_root / "syn" / "tampered-v0" / "data" / "main_data.hdf5", "a") as f:
        f["episode_0/rewards"][0] += 1.0
    with pytest.raises(DatasetError, match="do not match the sha256 recorded at export"):
        import_minari("syn/tampered-v0")
    ds = import_minari("syn/tampered-v0", verify=False)
    assert ds.rewards[0] == a["rewards"][0] + 1.0
    assert json.loads(ds.attrs["minari_source_provenance"])["content_sha256"]


def test_root_argument_and_missing_dataset(tmp_path, minari_root):
    other = tmp_path / "elsewhere"
    export_minari(arrays(), "syn/rooted-v0", root=other)
    assert (other / "syn" / "rooted-v0").exists() and not (minari_root / "syn" / "rooted-v0").exists()
    assert os.environ["MINARI_DATASETS_PATH"] == str(minari_root)
    assert_same(arrays(), import_minari("syn/rooted-v0", root=other))
    with pytest.raises(DatasetError, match="not found.*export-minari"):
        import_minari("syn/rooted-v0")


def test_cli_export_and_import(tiny_datasets, tmp_path, capsys):
    src = load_dataset(tiny_datasets["BallCircle"])
    assert cli.main(["data", "export-minari", tiny_datasets["BallCircle"], "--id", "o3bench/BallCircle-tiny-v0"]) == 0
    assert "infos['cost']" in capsys.readouterr().out
    out = tmp_path / "cli.hdf5"
    assert cli.main(["data", "import-minari", "o3bench/BallCircle-tiny-v0", "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    back = load_dataset(out)
    assert_same(src.arrays(), back)
    assert back.content_sha256() == src.content_sha256()
    assert cli.main(["data", "export-minari", tiny_datasets["BallCircle"], "--id", "o3bench/BallCircle-tiny-v0"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert cli.main(["data", "import-minari", "o3bench/absent-v0", "--out", str(tmp_path / "x.hdf5")]) == 2
    assert "not found" in capsys.readouterr().err
