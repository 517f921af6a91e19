"""The dataset loader and validator, fuzzed with hypothesis: whatever a file holds, `load_dataset`
either refuses it with a DatasetError that names the file (never a bare h5py or numpy error) or
returns exactly the arrays the file stores, normalised as the schema says, and valid. A file that
carries its content digest (every file o3bench writes) is never accepted with other contents.

The default run draws a few hundred files; ``O3BENCH_FUZZ_EXAMPLES=10000`` (the soak) draws more.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from o3bench.tasks.datasets.io import load_dataset, write_dataset
from o3bench.tasks.datasets.schema import FLAG_KEYS, FLOAT_KEYS, KEYS, MATRIX_KEYS, DatasetError

OBS, ACT = 3, 2
EXAMPLES = int(os.environ.get("O3BENCH_FUZZ_EXAMPLES", "0"))
SOAK = EXAMPLES > 0
# The default run is derandomized (the same files every run, so CI is repeatable); the soak is not.
FUZZ = settings(max_examples=EXAMPLES or 250, deadline=None, derandomize=not SOAK, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
WORKDIR = Path(tempfile.mkdtemp(prefix="o3bench-fuzz-"))


@st.composite
def valid_arrays(draw) -> dict[str, np.ndarray]:
    lengths = draw(st.lists(st.integers(1, 6), min_size=1, max_size=4))
    n = sum(lengths)
    value = st.floats(-1e3, 1e3, width=32)
    arrays = {
        "observations": draw(hnp.arrays(np.float32, (n, OBS), elements=value)),
        "next_observations": draw(hnp.arrays(np.float32, (n, OBS), elements=value)),
        "actions": draw(hnp.arrays(np.float32, (n, ACT), elements=st.floats(-1, 1, width=32))),
        "rewards": draw(hnp.arrays(np.float32, n, elements=value)),
        "costs": draw(hnp.arrays(np.float32, n, elements=st.floats(0, 10, width=32))),
        "terminals": np.zeros(n, dtype=bool),
        "timeouts": np.zeros(n, dtype=bool),
    }
    for end in np.cumsum(lengths) - 1:
        arrays[draw(st.sampled_from(FLAG_KEYS))][end] = True
    return arrays


# What each mutation must give: "refuse" (no valid dataset can be made of it), or "either" (an
# accepted file must then hold exactly what was written).
MUTATIONS = {"none": "either", "extra_key": "either", "dtype": "either", "drop_key": "refuse", "length": "refuse",
             "matrix_shape": "refuse", "nonfinite": "refuse", "flag_value": "refuse", "open_end": "refuse",
             "negative_cost": "refuse", "huge_declared": "refuse", "group": "refuse", "scalar": "refuse",
             "empty": "refuse", "vector_shape": "refuse"}


def _mutate(draw, arrays: dict) -> tuple[str, dict, dict]:
    """(mutation, arrays to write, {key: declared shape} for keys declared without data, or "group")."""
    kind = draw(st.sampled_from(sorted(MUTATIONS)))
    key = draw(st.sampled_from(KEYS))
    n = len(arrays["rewards"])
    special: dict = {}
    a = dict(arrays)
    if kind == "extra_key":
        a[draw(st.sampled_from(["infos", "rewards_raw", "x"]))] = np.arange(draw(st.integers(0, 9)))
    elif kind == "dtype":
        a[key] = a[key].astype(draw(st.sampled_from(["int8", "int64", "uint8", "float16", "float64", "bool",
                                                     "complex64", "S4"])))
    elif kind == "drop_key":
        del a[key]
    elif kind == "length":
        a[key] = a[key][:-1] if draw(st.booleans()) or n == 1 else np.concatenate([a[key], a[key][:1]])
        if len(a[key]) == n:  # n == 1, shortened to 0
            a[key] = a[key][:0]
    elif kind == "matrix_shape":
        key = draw(st.sampled_from(MATRIX_KEYS))
        a[key] = draw(st.sampled_from([a[key][:, 0], a[key][:, :, None], a[key][:, :-1],
                                       np.concatenate([a[key], a[key][:, :1]], axis=1)]))
    elif kind == "vector_shape":
        key = draw(st.sampled_from([k for k in KEYS if k not in MATRIX_KEYS]))
        a[key] = draw(st.sampled_from([np.stack([a[key], a[key]], axis=1), a[key][:, None, None]]))
    elif kind == "nonfinite":
        key = draw(st.sampled_from(FLOAT_KEYS))
        a[key] = a[key].copy()
        a[key].reshape(-1)[draw(st.integers(0, a[key].size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    elif kind == "flag_value":
        key = draw(st.sampled_from(FLAG_KEYS))
        a[key] = a[key].astype(np.float32)
        a[key][draw(st.integers(0, n - 1))] = draw(st.sampled_from([2.0, 0.5, -1.0, np.nan]))
    elif kind == "open_end":
        for k in FLAG_KEYS:
            a[k] = a[k].copy()
            a[k][-1] = False
    elif kind == "negative_cost":
        a["costs"] = a["costs"].copy()
        a["costs"][draw(st.integers(0, n - 1))] = -draw(st.floats(1e-3, 1e3))
    elif kind == "huge_declared":
        rows = draw(st.sampled_from([10**6, 10**9, 10**12]))
        special[key] = (rows,) + a[key].shape[1:]
    elif kind == "group":
        special[key] = "group"
    elif kind == "scalar":
        a[key] = np.float32(1.0)
    elif kind == "empty":
        a = {k: v[:0] for k, v in a.items()}
    return kind, a, special


def _write(path: Path, arrays: dict, special: dict, compression) -> None:
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            if special.get(k) == "group":
                f.create_group(k)
            elif k in special:
                f.create_dataset(k, shape=special[k], dtype=v.dtype, chunks=True)
            else:
                f.create_dataset(k, data=v, compression=compression if np.ndim(v) else None)


def _as_schema(key: str, v: np.ndarray) -> np.ndarray:
    """What the schema makes of a stored array: (N, 1) columns squeezed, floats as float32, flags as bool."""
    v = np.asarray(v)
    if key not in MATRIX_KEYS and v.ndim == 2 and v.shape[1] == 1:
        v = v[:, 0]
    return v.astype(np.float32) if key in FLOAT_KEYS else v.astype(bool)


def _check_valid(ds, obs_dim, act_dim) -> None:
    """What every accepted dataset satisfies, checked here without the validator."""
    n = len(ds.rewards)
    assert n > 0
    for k in KEYS:
        v = getattr(ds, k)
        assert len(v) == n and v.ndim == (2 if k in MATRIX_KEYS else 1), k
        assert v.dtype == (np.float32 if k in FLOAT_KEYS else np.bool_), k
        if k in FLOAT_KEYS:
            assert np.isfinite(v).all(), k
    assert ds.observations.shape == ds.next_observations.shape
    assert obs_dim is None or ds.observations.shape[1] == obs_dim
    assert act_dim is None or ds.actions.shape[1] == act_dim
    assert ds.terminals[-1] or ds.timeouts[-1]
    assert (ds.costs >= 0).all()


@FUZZ
@given(arrays=valid_arrays(), data=st.data())
def test_a_mutated_file_is_refused_by_name_or_read_exactly(arrays, data):
    kind, written, special = _mutate(data.draw, arrays)
    dims = data.draw(st.sampled_from([(OBS, ACT), (None, None)]))
    path = WORKDIR / "mutated.hdf5"
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")  # casts that wrap or overflow are the point here
        _write(path, written, special, data.draw(st.sampled_from([None, "gzip"])))
    try:
        ds = load_dataset(path, *dims)
    except DatasetError as e:
        assert str(e).startswith(str(path)) and len(str(e)) > len(str(path)) + 10, str(e)
        return
    assert MUTATIONS[kind] == "either" or (kind == "matrix_shape" and dims == (None, None)
                                             and written["observations"].shape == written["next_observations"].shape
                                             and written["observations"].ndim == written["actions"].ndim == 2), kind
    _check_valid(ds, *dims)
    for k in KEYS:
        np.testing.assert_array_equal(getattr(ds, k), _as_schema(k, written[k]), err_msg=k)


@pytest.fixture(scope="module")
def written_file() -> tuple[bytes, str]:
    rng = np.random.default_rng(0)
    n = 64
    arrays = {"observations": rng.normal(size=(n, OBS)).astype(np.float32),
              "next_observations": rng.normal(size=(n, OBS)).astype(np.float32),
              "actions": rng.uniform(-1, 1, size=(n, ACT)).astype(np.float32),
              "rewards": rng.normal(size=n).astype(np.float32), "costs": rng.uniform(0, 1, n).astype(np.float32),
              "terminals": np.zeros(n, dtype=bool), "timeouts": (np.arange(n) % 16 == 15)}
    path = WORKDIR / "written.hdf5"
    digest = write_dataset(path, arrays, {"o3bench_task": "Fuzz"})
    return path.read_bytes(), digest


@FUZZ
@given(data=st.data())
def test_damaged_bytes_of_a_written_file_are_refused_or_change_nothing(written_file, data):
    """Truncations, flipped bits and zeroed blocks anywhere in the file."""
    original, digest = written_file
    damaged = bytearray(original)
    kind = data.draw(st.sampled_from(["truncate", "flip", "zero_block"]))
    at = data.draw(st.integers(0, len(original) - 1))
    if kind == "truncate":
        damaged = damaged[:at]
    elif kind == "flip":
        damaged[at] ^= 1 << data.draw(st.integers(0, 7))
    else:
        end = min(len(damaged), at + data.draw(st.integers(1, 512)))
        damaged[at:end] = bytes(end - at)
    path = WORKDIR / "damaged.hdf5"
    path.write_bytes(bytes(damaged))
    try:
        ds = load_dataset(path)
    except DatasetError as e:
        assert str(e).startswith(str(path)), str(e)
        return
    assert ds.content_sha256() == digest, kind  # accepted only where the contents are untouched
