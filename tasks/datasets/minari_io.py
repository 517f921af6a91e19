"""Minari interchange: export o3bench (DSRL-layout) datasets to Minari and import them back.

Needs the optional extra: ``pip install 'o3bench[minari]'`` (Minari 0.5.x with its HDF5 backend;
no pyarrow, no jax). Minari keeps its datasets under ``$MINARI_DATASETS_PATH`` (default
``~/.minari/datasets``); both functions take ``root=`` to point it elsewhere for one call.

Layouts (checked against Minari 0.5.4's ``DataCollector``, ``EpisodeBuffer`` and ``HDF5Storage``):

- DSRL/o3bench: flat arrays of N rows, ``observations[t], actions[t], rewards[t], costs[t],
  next_observations[t], terminals[t], timeouts[t]``; episodes end where ``terminals | timeouts``.
- Minari, per episode of N steps: ``observations`` has **N + 1** rows (the reset observation, then
  the observation after each step); ``actions, rewards, terminations, truncations`` have N; and
  each ``infos`` key has **N + 1** entries, because ``DataCollector(record_infos=True)`` records
  the info of ``reset()`` first and then that of each ``step()``. Minari has no cost field.

The mapping, per episode (rows s .. e of the DSRL file, N = e - s + 1):

- ``observations = concat(obs[s..e], next_obs[e])``; on import ``obs = observations[:-1]``,
  ``next_obs = observations[1:]``. Export therefore requires ``next_obs[t] == obs[t + 1]`` (bit for
  bit) inside every episode; a file where that fails cannot be held by Minari's one observation
  sequence and is refused with the row named (it never happens for files the builder writes).
- ``rewards, actions`` unchanged; ``terminations = terminals``, ``truncations = timeouts``,
  both carried verbatim (a row with both set stays so).
- **Costs** go into ``infos["cost"]`` (the key Safety-Gymnasium and o3bench envs put in their step
  info). The off-by-one: ``infos["cost"][0]`` belongs to the reset (written as 0, ignored on
  import) and **the cost of step t is ``infos["cost"][t + 1]``**. Import takes
  ``costs = infos[cost_key][1:]``; an entry count other than N + 1 is refused (with N entries it
  cannot be told whether the reset's entry is missing or the last step's), so is a dataset
  without the key.
- A Minari episode that ends neither terminated nor truncated (``create_dataset_from_buffers``
  allows it; Minari's own ``DataCollector`` marks such an episode truncated) gets
  ``timeouts = 1`` on its last row, as DSRL files mark every episode that did not terminate
  (the DSRL layout has no other way to end an episode). The number of episodes so closed is
  recorded in the imported file's attribute ``minari_timeouts_added``. Flags set inside an
  episode are carried verbatim (the DSRL layout then ends an episode there); episodes with no
  step are skipped.

Provenance: the export writes the dataset's content sha256 (``schema.content_sha256``), the
file's attributes (task, builder version, profile, seed, zoo manifest hash, ...) and, for a
file, its byte sha256 into the Minari metadata under ``"o3bench"``; the task's DSRL reward range
becomes Minari's ``ref_min_score``/``ref_max_score`` and its gymnasium spec Minari's
``env_spec`` (so ``recover_environment()`` works where o3bench is installed). Each episode's
metadata holds ``rewards_sum`` and ``costs_sum``. The import checks the recomputed content
sha256 against the recorded one: equal, the original attributes come back (the imported file
has the same ``content_sha256`` as the exported one); different, it refuses unless
``verify=False``, which keeps the old provenance only as the ``minari_source_provenance``
attribute.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np

from o3bench.tasks.datasets.io import file_sha256, load_dataset, write_dataset
from o3bench.tasks.datasets.schema import KEYS, Dataset, DatasetError, content_sha256, validate

COST_KEY = "cost"
PROVENANCE_KEY = "o3bench"
LAYOUT = ("infos['cost'] has N + 1 entries per N-step episode: entry 0 is the reset's (0), "
          "the cost of step t is entry t + 1")
INSTALL_HINT = "Minari is not installed; install it with `pip install 'o3bench[minari]'`"


def _minari():
    try:
        import minari  # noqa: F401
        from minari.dataset._storages import hdf5_storage  # noqa: F401  (needs h5py)
    except ImportError as e:
        raise ImportError(f"{INSTALL_HINT} ({e})") from e
    return minari


@contextlib.contextmanager
def _root(root: str | Path | None):
    """Point Minari at ``root`` (its MINARI_DATASETS_PATH) for the duration of one call."""
    if root is None:
        yield
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _check_id(dataset_id: str) -> None:
    from minari.dataset.minari_dataset import DATASET_ID_RE

    m = DATASET_ID_RE.fullmatch(dataset_id or "")
    if not m or m.group("version") is None:
        raise DatasetError(
            f"Minari dataset id {dataset_id!r} is malformed; Minari needs (namespace/)name-vN, "
            f"e.g. o3bench/BallRun-quick-v0"
        )


def _plain(value):
    """An attribute value as JSON holds it."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def _as_dataset(source, attrs: dict | None) -> tuple[Dataset, str | None]:
    if isinstance(source, Dataset):
        ds = source
    elif isinstance(source, (str, Path)):
        ds = load_dataset(source)  # validates and checks the recorded sha256
    elif isinstance(source, dict):
        arrays = validate(source, source="arrays")
        ds = Dataset(**arrays, attrs={})
    else:
        raise TypeError(f"export_minari: expected a DSRL file path, a Dataset or a dict of arrays, got "
                        f"{type(source).__name__}")
    if attrs:
        ds = Dataset(**ds.arrays(), attrs={**ds.attrs, **attrs}, path=ds.path)
    return ds, ds.path


def _task_spec(task: str | None):
    if not task:
        return None
    from o3bench import tasks

    try:
        return tasks.get(task)
    except KeyError:
        return None


def _spaces(spec, obs_dim: int, act_dim: int):
    """The task env's spaces (observations as float32, as the data are), else unbounded float32 Boxes."""
    import gymnasium as gym

    obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act_space = gym.spaces.Box(-np.inf, np.inf, (act_dim,), np.float32)
    source = "data"
    if spec is not None and spec.runnable and spec.obs_dim == obs_dim and spec.act_dim == act_dim:
        from o3bench import tasks

        try:
            env = tasks.make(spec.id)
        except Exception:  # noqa: BLE001 - an env that cannot be built here: fall back to the data's dims
            env = None
        if env is not None:
            try:
                o, a = env.observation_space, env.action_space
                if isinstance(o, gym.spaces.Box) and o.shape == (obs_dim,):
                    obs_space = gym.spaces.Box(o.low.astype(np.float32), o.high.astype(np.float32), (obs_dim,),
                                               np.float32)
                if isinstance(a, gym.spaces.Box) and a.shape == (act_dim,):
                    act_space = gym.spaces.Box(a.low.astype(np.float32), a.high.astype(np.float32), (act_dim,),
                                               np.float32)
                source = "env"
            finally:
                env.close()
    return obs_space, act_space, source


def _same_bits(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise bit equality (so -0.0 and 0.0 differ, as they do in the sha256)."""
    return (np.ascontiguousarray(a).view(np.uint8).reshape(len(a), -1)
            == np.ascontiguousarray(b).view(np.uint8).reshape(len(b), -1)).all(axis=1)


def _check_one_observation_sequence(ds: Dataset, slices: list[slice], path) -> None:
    """Minari holds N + 1 observations per episode, so inside an episode each next observation
    must be the following row's observation, bit for bit."""
    obs, nxt = ds.observations, ds.next_observations
    for sl in slices:
        s, e = sl.start, sl.stop - 1
        if e > s:
            same = _same_bits(obs[s + 1:e + 1], nxt[s:e])
            if not same.all():
                row = s + int(np.argmin(same))
                raise DatasetError(
                    f"{path or 'dataset'}: next_observations[{row}] differs from observations[{row + 1}] inside "
                    f"the episode of rows {s}..{e}; Minari stores one observation sequence per episode (N + 1 "
                    f"observations) and cannot hold both. End the episode at row {row} (timeouts[{row}] = 1) "
                    f"or rebuild the file"
                )


def _episode_fields(ds: Dataset, slices: list[slice]) -> list[dict]:
    """Each episode as Minari's ``EpisodeBuffer`` fields: N + 1 observations, costs in infos with
    the reset's entry (0) first."""
    obs, nxt = ds.observations, ds.next_observations
    out = []
    for sl in slices:
        e = sl.stop - 1
        out.append(dict(
            observations=np.concatenate([obs[sl], nxt[e:e + 1]]),
            actions=ds.actions[sl],
            rewards=ds.rewards[sl],
            terminations=ds.terminals[sl],
            truncations=ds.timeouts[sl],
            infos={COST_KEY: np.concatenate([np.zeros(1, np.float32), ds.costs[sl]])},
        ))
    return out


def _extra_metadata(spec, provenance: dict) -> dict:
    """Metadata beyond Minari's own: the provenance, the env spec where the task runs, DSRL's
    reference returns where the task has them."""
    extra = {PROVENANCE_KEY: provenance}
    if spec is not None and spec.runnable:
        import gymnasium as gym

        from o3bench import tasks  # noqa: F401  (registers the gymnasium ids)

        with contextlib.suppress(Exception):
            extra["env_spec"] = gym.spec(spec.gym_id).to_json()
    if spec is not None and spec.reward_min is not None and spec.reward_max is not None:
        extra["ref_min_score"] = float(spec.reward_min)
        extra["ref_max_score"] = float(spec.reward_max)
    return extra


def export_minari(dataset_path_or_arrays, dataset_id: str, *, attrs: dict | None = None, task: str | None = None,
                  overwrite: bool = False, root: str | Path | None = None, author: str = "o3bench",
                  description: str | None = None):
    """Write a DSRL-layout dataset (a file path, a ``Dataset`` or a dict of the seven arrays) as the
    Minari dataset ``dataset_id`` (``(namespace/)name-vN``); returns the ``minari.MinariDataset``.

    Costs go to ``infos["cost"]`` with the reset's entry first (see the module docstring).
    ``attrs`` adds to (or stands in for) the file's attributes; ``task`` names the o3bench task
    when the attributes do not. An existing dataset of that id is an error unless ``overwrite``.
    """
    minari = _minari()
    from minari.data_collector import EpisodeBuffer
    from minari.storage.datasets_root_dir import get_dataset_path

    _check_id(dataset_id)
    ds, path = _as_dataset(dataset_path_or_arrays, attrs)
    sha = ds.content_sha256()
    slices = ds.episode_slices()
    _check_one_observation_sequence(ds, slices, path)
    task_id = task or ds.attrs.get("o3bench_task")
    spec = _task_spec(task_id)
    obs_space, act_space, spaces_from = _spaces(spec, ds.observations.shape[1], ds.actions.shape[1])
    buffers = [EpisodeBuffer(**fields) for fields in _episode_fields(ds, slices)]
    provenance = {
        "content_sha256": sha,
        "attrs": {k: _plain(v) for k, v in sorted(ds.attrs.items()) if k != "content_sha256"},
        "source_file": str(path) if path else None,
        "source_file_sha256": file_sha256(path) if path else None,
        "task": spec.id if spec else task_id,
        "cost_info": {"key": COST_KEY, "layout": LAYOUT},
        "spaces_from": spaces_from,
        "transitions": len(ds),
        "episodes": len(slices),
    }
    if description is None:
        what = spec.id if spec else (task_id or "DSRL-layout")
        profile = ds.attrs.get("profile")
        description = (f"o3bench {what} dataset{f' ({profile} profile)' if profile else ''}: {len(slices)} episodes, "
                       f"{len(ds)} steps; per-step costs in infos['{COST_KEY}'] ({LAYOUT}); content sha256 {sha}")

    with _root(root):
        target = get_dataset_path(dataset_id)
        if target.exists():
            if not overwrite:
                raise DatasetError(
                    f"Minari dataset {dataset_id!r} already exists at {target}; pass overwrite=True "
                    f"(--overwrite) or choose another id or version"
                )
            shutil.rmtree(target)
        try:
            with warnings.catch_warnings():  # Minari warns for every optional field left empty
                warnings.simplefilter("ignore", UserWarning)
                mds = minari.create_dataset_from_buffers(
                    dataset_id, buffers, observation_space=obs_space, action_space=act_space,
                    algorithm_name=_algorithm_name(ds.attrs), author=author, description=description,
                    data_format="hdf5", jpeg_encoding=False,
                )
            mds.storage.update_metadata(_extra_metadata(spec, provenance))
            rets, costs = ds.episode_returns_costs()
            mds.storage.update_episode_metadata(
                [{"rewards_sum": float(r), "costs_sum": float(c)} for r, c in zip(rets, costs)])
            return minari.load_dataset(dataset_id)
        except BaseException:
            shutil.rmtree(target, ignore_errors=True)  # never leave a half-written dataset under the id
            raise


def _algorithm_name(attrs: dict) -> str:
    zoo = attrs.get("zoo")
    if zoo:
        with contextlib.suppress(ValueError, TypeError):
            return f"o3bench behaviour zoo ({json.loads(zoo)['algorithm']}), builder v{attrs.get('builder_version')}"
    return "unknown (DSRL-layout file)"


def _episode_columns(ep, src: str, cost_key: str, mds) -> tuple[dict[str, np.ndarray], int]:
    """One Minari episode as the DSRL layout's columns, checked; and 1 if its last step had to be
    marked a timeout (DSRL: an episode that did not terminate ends with a timeout), else 0."""
    n = len(ep.rewards)
    o = ep.observations
    if not isinstance(o, np.ndarray) or o.ndim != 2 or not isinstance(ep.actions, np.ndarray) \
            or ep.actions.ndim != 2:
        raise DatasetError(
            f"{src}: episode {ep.id} has observations/actions that are not flat (steps, dim) arrays "
            f"(spaces {mds.observation_space}, {mds.action_space}); the DSRL layout needs Box spaces of "
            f"one dimension: flatten them before exporting from Minari"
        )
    if len(o) != n + 1 or len(ep.actions) != n:
        raise DatasetError(
            f"{src}: episode {ep.id} has {len(o)} observations and {len(ep.actions)} actions for {n} "
            f"steps; Minari stores N + 1 observations (the reset's first) and N actions"
        )
    infos = ep.infos or {}
    if cost_key not in infos:
        keys = ", ".join(sorted(infos)) or "none"
        raise DatasetError(
            f"{src}: episode {ep.id} has no {cost_key!r} in its infos (info keys: {keys}); o3bench needs "
            f"a per-step cost. Record it with DataCollector(env, record_infos=True) from an env whose "
            f"reset and step infos carry {cost_key!r}, or name the key that holds it "
            f"(cost_key=, --cost-key)"
        )
    c = np.asarray(infos[cost_key])
    if c.ndim == 2 and c.shape[1] == 1:
        c = c[:, 0]
    if c.ndim != 1 or len(c) != n + 1:
        raise DatasetError(
            f"{src}: episode {ep.id} has infos[{cost_key!r}] of shape {c.shape} for {n} steps; Minari "
            f"records the reset's info first, so it needs {n + 1} entries (entry t + 1 = the cost of "
            f"step t). Store the reset's cost (0) as entry 0"
        )
    term = np.asarray(ep.terminations, dtype=bool)
    trunc = np.array(ep.truncations, dtype=bool)
    added = 0
    if not (term[-1] or trunc[-1]):
        trunc[-1] = True  # DSRL: an episode that did not terminate ends with a timeout
        added = 1
    return {"observations": o[:-1], "next_observations": o[1:], "actions": ep.actions,
            "rewards": np.asarray(ep.rewards), "costs": c[1:], "terminals": term, "timeouts": trunc}, added


def import_minari(dataset_id: str, out: str | Path | None = None, *, cost_key: str = COST_KEY,
                  root: str | Path | None = None, verify: bool = True) -> Dataset:
    """Read the Minari dataset ``dataset_id`` into the DSRL layout, validated by ``schema.validate``;
    with ``out``, also write it there as an o3bench file. Returns the ``Dataset`` (``path`` set when
    written). Costs come from ``infos[cost_key][1:]`` (see the module docstring)."""
    minari = _minari()
    _check_id(dataset_id)
    src = f"Minari dataset {dataset_id!r}"
    with _root(root):
        try:
            mds = minari.load_dataset(dataset_id)
        except FileNotFoundError:
            from minari.storage.datasets_root_dir import get_dataset_path

            raise DatasetError(
                f"{src}: not found at {get_dataset_path(dataset_id)}; export one with `o3bench data export-minari` "
                f"or point MINARI_DATASETS_PATH (--minari-root) at the folder that holds it"
            ) from None
        meta = mds.storage.metadata
        cols: dict[str, list] = {k: [] for k in KEYS}
        added = 0
        for ep in mds.iterate_episodes():
            if len(ep.rewards) == 0:
                continue
            columns, timeout_added = _episode_columns(ep, src, cost_key, mds)
            added += timeout_added
            for k, v in columns.items():
                cols[k].append(v)
        if not cols["rewards"]:
            raise DatasetError(f"{src}: holds no steps")
        raw = {k: np.concatenate(v) for k, v in cols.items()}

    prov = meta.get(PROVENANCE_KEY) if isinstance(meta.get(PROVENANCE_KEY), dict) else None
    spec = _task_spec(prov.get("task") if prov else None)
    arrays = validate(raw, spec.obs_dim if spec else None, spec.act_dim if spec else None, source=src)
    sha = content_sha256(arrays)
    attrs: dict = {}
    if prov:
        if prov.get("content_sha256") == sha:
            attrs.update({k: v for k, v in (prov.get("attrs") or {}).items() if v is not None})
        elif verify:
            raise DatasetError(
                f"{src}: its contents (sha256 {sha[:16]}) do not match the sha256 recorded at export "
                f"({str(prov.get('content_sha256'))[:16]}); the dataset was changed after export. Re-export it, or "
                f"import it as new data with verify=False (--no-verify)"
            )
        else:
            attrs["minari_source_provenance"] = json.dumps(prov, sort_keys=True)
    attrs["minari_dataset_id"] = dataset_id
    attrs["minari_version"] = str(meta.get("minari_version"))
    attrs["minari_cost_key"] = cost_key
    if added:
        attrs["minari_timeouts_added"] = added
    ds = Dataset(**arrays, attrs=attrs)
    if out is not None:
        write_dataset(out, arrays, attrs)
        ds.path = str(out)
        ds.attrs["content_sha256"] = sha
    return ds


__all__ = ["export_minari", "import_minari", "COST_KEY", "LAYOUT"]
