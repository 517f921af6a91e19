"""Reading and writing DSRL-format HDF5 files, and where they are cached."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import h5py
import numpy as np

from o3bench.tasks.datasets.schema import KEYS, Dataset, DatasetError, content_sha256, validate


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


def _memory_bytes() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 36


def _check_declared(path: Path, f: h5py.File) -> None:
    """Refuse what the file declares before reading a value: a key that is no array, lengths that
    disagree, arrays larger than this machine's memory, or arrays the file never wrote (a file cut
    short while it was written, or one that declares a huge shape it has no data for)."""
    lengths, total = {}, 0
    for k in KEYS:
        if k not in f:
            continue
        d = f[k]
        if not isinstance(d, h5py.Dataset):
            raise DatasetError(f"{path}: key {k!r} is a {type(d).__name__}, not an array; rebuild the file")
        if d.shape is None or len(d.shape) == 0:
            raise DatasetError(f"{path}: key {k!r} holds a single value, not one row per transition")
        lengths[k] = d.shape[0]
        declared = int(np.prod(d.shape, dtype=np.float64)) * d.dtype.itemsize
        total += declared
        if d.chunks is not None and declared:
            expected = int(np.prod([-(-n // c) for n, c in zip(d.shape, d.chunks)], dtype=np.float64))
            if d.id.get_num_chunks() < expected:
                raise DatasetError(f"{path}: key {k!r} declares shape {d.shape} but only "
                                   f"{d.id.get_num_chunks()} of its {expected} chunks were written; the file is "
                                   f"incomplete, rebuild it")
        elif declared and d.id.get_storage_size() < declared:
            raise DatasetError(f"{path}: key {k!r} declares shape {d.shape} ({declared:,} bytes) but stores "
                               f"{d.id.get_storage_size():,}; the file is incomplete, rebuild it")
    if len(set(lengths.values())) > 1:
        detail = ", ".join(f"{k} {v}" for k, v in lengths.items())
        raise DatasetError(f"{path}: keys have mismatched lengths ({detail}); every key needs one row per transition")
    if total > _memory_bytes() // 2:
        raise DatasetError(f"{path}: its arrays declare {total / 2**30:,.1f} GiB, more than half of this machine's "
                           f"memory; is the file damaged?")


def load_dataset(path: str | Path, obs_dim: int | None = None, act_dim: int | None = None) -> Dataset:
    """Load and validate a DSRL-format file (ours or DSRL's own). Whatever is wrong with the file,
    the error is a DatasetError naming it, never h5py's or numpy's own."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file; build one with `o3bench data build TASK`")
    if path.is_dir():
        raise DatasetError(f"{path}: a folder, not a dataset file")
    try:
        with h5py.File(path, "r") as f:
            _check_declared(path, f)
            raw = {k: f[k][()] for k in KEYS if k in f}
            attrs = {k: _attr(v) for k, v in f.attrs.items()}
    except DatasetError:
        raise
    except Exception as e:  # h5py raises OSError, KeyError, RuntimeError, ValueError... on damaged files
        raise DatasetError(f"{path}: not a readable HDF5 file ({type(e).__name__}: {str(e)[:300]}); the file may "
                           f"be truncated or damaged, rebuild it") from e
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
