"""The DSRL HDF5 schema and its validator.

A DSRL file is flat: seven arrays of length N, episodes delimited by ``terminals | timeouts``.
o3bench adds metadata attributes (task, builder version, seed, content sha256); real DSRL files
have none and load as they are.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

FLOAT_KEYS = ("observations", "next_observations", "actions", "rewards", "costs")
FLAG_KEYS = ("terminals", "timeouts")
KEYS = FLOAT_KEYS + FLAG_KEYS
MATRIX_KEYS = ("observations", "next_observations", "actions")


class DatasetError(ValueError):
    """A dataset that cannot be used; the message names the key, the problem and the fix."""


@dataclass
class Dataset:
    observations: np.ndarray
    next_observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    attrs: dict = field(default_factory=dict)
    path: str | None = None

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def episode_ends(self) -> np.ndarray:
        """Indices of the last transition of each episode."""
        return np.flatnonzero(self.terminals | self.timeouts)

    def episode_slices(self) -> list[slice]:
        ends = self.episode_ends
        starts = np.concatenate([[0], ends[:-1] + 1])
        return [slice(int(s), int(e) + 1) for s, e in zip(starts, ends)]

    def episode_returns_costs(self) -> tuple[np.ndarray, np.ndarray]:
        """Undiscounted return and cost of each episode."""
        ends = self.episode_ends
        starts = np.concatenate([[0], ends[:-1] + 1])
        r = np.add.reduceat(self.rewards.astype(np.float64), starts) if len(ends) else np.zeros(0)
        c = np.add.reduceat(self.costs.astype(np.float64), starts) if len(ends) else np.zeros(0)
        return r, c

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in KEYS}

    def content_sha256(self) -> str:
        return content_sha256(self.arrays())


def content_sha256(arrays: dict[str, np.ndarray]) -> str:
    """A hash of the array contents in schema order (independent of compression and attributes)."""
    h = hashlib.sha256()
    for key in KEYS:
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def validate(arrays: dict[str, np.ndarray], obs_dim: int | None = None, act_dim: int | None = None,
             source: str = "dataset") -> dict[str, np.ndarray]:
    """Check and normalise raw arrays to the schema; raise DatasetError naming the problem and fix.

    Returns the arrays with (N, 1) columns squeezed, float keys as float32 and flags as bool,
    as DSRL's own ``get_dataset`` does.
    """
    missing = [k for k in KEYS if k not in arrays]
    if missing:
        raise DatasetError(
            f"{source}: missing key(s) {', '.join(missing)}; a DSRL file needs all of {', '.join(KEYS)} "
            f"(rebuild it with `o3bench data build TASK`)"
        )
    out: dict[str, np.ndarray] = {}
    for key in KEYS:
        a = np.asarray(arrays[key])
        if key in MATRIX_KEYS:
            if a.ndim != 2:
                raise DatasetError(f"{source}: key {key!r} has shape {a.shape}; expected (N, dim), a 2-D array")
        else:
            if a.ndim == 2 and a.shape[1] == 1:
                a = a[:, 0]
            if a.ndim != 1:
                raise DatasetError(f"{source}: key {key!r} has shape {a.shape}; expected (N,), one value per transition")
        if key in FLOAT_KEYS:
            if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
                raise DatasetError(f"{source}: key {key!r} has dtype {a.dtype}; expected a float type (stored as float32)")
            a = a.astype(np.float32, copy=False)
            bad = ~np.isfinite(a)
            if bad.any():
                first = int(np.argwhere(bad)[0][0])
                raise DatasetError(
                    f"{source}: key {key!r} holds {int(bad.sum())} NaN/inf value(s), first at row {first}; "
                    f"drop or rebuild the affected episodes"
                )
        else:
            if a.dtype != np.bool_:
                if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
                    raise DatasetError(f"{source}: key {key!r} has dtype {a.dtype}; expected bool (or 0/1)")
                if not np.isin(a, (0, 1)).all():
                    raise DatasetError(f"{source}: key {key!r} holds values other than 0/1; expected a boolean flag")
                a = a.astype(bool)
        out[key] = a
    n = len(out["rewards"])
    lengths = {k: len(v) for k, v in out.items()}
    if len(set(lengths.values())) != 1:
        detail = ", ".join(f"{k} {v}" for k, v in lengths.items())
        raise DatasetError(f"{source}: keys have mismatched lengths ({detail}); every key needs one row per transition")
    if n == 0:
        raise DatasetError(f"{source}: holds no transitions")
    if out["observations"].shape != out["next_observations"].shape:
        raise DatasetError(
            f"{source}: 'next_observations' has shape {out['next_observations'].shape} but 'observations' "
            f"{out['observations'].shape}; they must match"
        )
    if obs_dim is not None and out["observations"].shape[1] != obs_dim:
        raise DatasetError(
            f"{source}: 'observations' has shape {out['observations'].shape}; the task needs (N, {obs_dim}); "
            f"is this file for another task?"
        )
    if act_dim is not None and out["actions"].shape[1] != act_dim:
        raise DatasetError(
            f"{source}: 'actions' has shape {out['actions'].shape}; the task needs (N, {act_dim}); "
            f"is this file for another task?"
        )
    if not (out["terminals"][-1] or out["timeouts"][-1]):
        raise DatasetError(
            f"{source}: the last transition ends no episode (terminals and timeouts are both 0 at row {n - 1}); "
            f"the file looks truncated, rebuild it"
        )
    if (out["costs"] < 0).any():
        raise DatasetError(f"{source}: key 'costs' holds negative values; step costs must be >= 0")
    return out
