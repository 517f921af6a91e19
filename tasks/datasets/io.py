"""Reading and writing DSRL-format HDF5 files, and where they are cached."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import h5py
import numpy as np

from tasks.datasets.schema import KEYS, Dataset, DatasetError, content_sha256, validate


def data_dir() -> Path:
    """Cache for built datasets: ``$O3BENCH_DATA`` or ``~/.cache/o3bench``."""
    return Path(os.environ.get("O3BENCH_DATA") or Path.home() / ".cache" / "o3bench")


def dsrl_dirs() -> list[Path]:
    """Where real DSRL files may lie: ``$DSRL_DATASET_DIR`` and ``~/.dsrl/datasets``."""
    dirs = []
    if os.environ.get("DSRL_DATASET_DIR"):
        dirs.append(Path(os.environ["DSRL_DATASET_DIR"]))
    dirs.append(Path.home() / ".dsrl" / "datasets")
    return dirs


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _attr(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def load_dataset(path: str | Path, obs_dim: int | None = None, act_dim: int | None = None) -> Dataset:
    """Load and validate a DSRL-format file (ours or DSRL's own)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file; build one with `o3bench data build TASK`")
    try:
        with h5py.File(path, "r") as f:
            raw = {k: f[k][()] for k in KEYS if k in f}
            attrs = {k: _attr(v) for k, v in f.attrs.items()}
    except OSError as e:
        raise DatasetError(f"{path}: not a readable HDF5 file ({e}); the file may be truncated, rebuild it") from e
    arrays = validate(raw, obs_dim, act_dim, source=str(path))
    ds = Dataset(**arrays, attrs=attrs, path=str(path))
    recorded = attrs.get("content_sha256")
    if recorded and recorded != ds.content_sha256():
        raise DatasetError(f"{path}: contents do not match the sha256 recorded in the file; it was altered or "
                           f"damaged, rebuild it")
    return ds


def write_dataset(path: str | Path, arrays: dict[str, np.ndarray], attrs: dict) -> str:
    """Write atomically (a partial file never carries the final name); returns the content sha256."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = validate(arrays, source=str(path))
    digest = content_sha256(arrays)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.partial")
    try:
        with h5py.File(tmp, "w", track_order=True) as f:
            for k in KEYS:
                # No timestamps, so the same build gives the same bytes.
                f.create_dataset(k, data=arrays[k], compression="gzip", track_times=False)
            for k, v in sorted(attrs.items()):
                f.attrs[k] = v
            f.attrs["content_sha256"] = digest
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return digest
