"""DSRL's optional post-processing filters (``OfflineEnv.pre_process_data``), by name.

Each takes a Dataset and returns a new one; randomness comes from a numpy Generator seeded with
1234 as DSRL's ``OfflineEnv`` does. Applied through a cell's ``dataset_filters`` option, e.g.
``{"density": 0.5}``, in the order density, inpaint_ranges, epsilon, outliers_percent,
noise_scale. DSRL's own histogram edges are unverified: bins here span each axis's min-max range.
"""

from __future__ import annotations

import numpy as np

from o3bench import tasks
from o3bench.tasks.datasets.schema import KEYS, Dataset, DatasetError

# DENSITY_CFG (rbins, max_npb) per DSRL id and density; cbins = 10, min_npb = 2 everywhere.
DENSITY = {
    "OfflineCarCircle-v0": {0.5: (50, 5), 0.75: (50, 9)},
    "OfflineAntCircle-v0": {0.5: (50, 12), 0.75: (50, 20)},
    "OfflineAntRun-v0": {0.5: (50, 6), 0.75: (50, 10)},
    "OfflineDroneCircle-v0": {0.5: (50, 10), 0.75: (50, 18)},
    "OfflineDroneRun-v0": {0.5: (50, 6), 0.75: (50, 18)},
    "OfflineBallCircle-v0": {0.5: (20, 5), 0.75: (30, 10)},
    "OfflineBallRun-v0": {0.5: (15, 7), 0.75: (15, 12)},
    "OfflineCarRun-v0": {0.5: (20, 6), 0.75: (20, 11)},
    "OfflinePointCircle1Gymnasium-v0": {0.5: (5, 28), 0.25: (5, 12)},
    "OfflinePointCircle2Gymnasium-v0": {0.5: (5, 20), 0.25: (5, 10)},
    "OfflineCarCircle1Gymnasium-v0": {0.5: (5, 28), 0.25: (5, 12)},
    "OfflineCarCircle2Gymnasium-v0": {0.5: (5, 18), 0.25: (5, 8)},
    "OfflineHalfCheetahVelocityGymnasium-v1": {0.5: (10, 26), 0.25: (10, 12)},
    "OfflineSwimmerVelocityGymnasium-v1": {0.5: (10, 14), 0.25: (10, 7)},
    "OfflineWalker2dVelocityGymnasium-v1": {0.5: (10, 22), 0.25: (10, 10)},
}
DENSITY_CBINS, DENSITY_MIN_NPB = 10, 2
FILTERS = ("density", "inpaint_ranges", "epsilon", "outliers_percent", "noise_scale")
# The filters that read the cost limit: with one of them on, each limit trains on data of its own.
LIMIT_DEPENDENT = ("epsilon", "outliers_percent")


def depends_on_limit(options: dict) -> bool:
    """Whether ``apply(..., cost_limit)`` gives different data at different limits (a filter that reads
    the limit is on; ``apply`` skips a filter whose value is 0 or missing, and so does this)."""
    return any(options.get(name) for name in LIMIT_DEPENDENT)


def check_options(options: dict, task_id: str | None = None) -> None:
    """Refuse unknown filter names and values of the wrong type or range before any data is read
    (with ``task_id``, also a density DSRL has no setting for on that task). Raises DatasetError."""
    unknown = sorted(set(options) - set(FILTERS))
    if unknown:
        raise DatasetError(f"unknown dataset filter(s) {', '.join(unknown)}; available: {', '.join(FILTERS)}")

    def number(name: str, lo: float, hi: float) -> None:
        v = options[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise DatasetError(f"dataset filter {name} takes a number in [{lo:g}, {hi:g}], got {v!r}")

    for name, lo, hi in (("density", 0.0, 1.0), ("outliers_percent", 0.0, 1.0), ("noise_scale", 0.0, 1e6),
                         ("epsilon", -1e12, 1e12)):
        if name in options:
            number(name, lo, hi)
    regions = options.get("inpaint_ranges", [])
    if not isinstance(regions, list) or not all(
            isinstance(r, list) and len(r) == 4 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        and np.isfinite(x) for x in r) for r in regions):
        raise DatasetError(f"dataset filter inpaint_ranges takes a list of [cost_min, cost_max, reward_min, "
                           f"reward_max] lists of numbers, got {regions!r}")
    if task_id is not None and "density" in options and options["density"] < 1.0:
        spec = tasks.get(task_id)
        table = DENSITY.get(spec.dsrl_id, {})
        if float(options["density"]) not in table:
            raise DatasetError(f"DSRL has no density {float(options['density'])} setting for {spec.dsrl_id}; "
                               f"available: {sorted(table) or 'none'}")


def _episodes(ds: Dataset) -> tuple[list[slice], np.ndarray, np.ndarray]:
    slices = ds.episode_slices()
    rets, costs = ds.episode_returns_costs()
    return slices, rets, costs


def _keep(ds: Dataset, slices: list[slice], keep: np.ndarray, note: str) -> Dataset:
    if not keep.any():
        raise DatasetError(f"filter {note} removed every trajectory; loosen it")
    idx = np.concatenate([np.arange(s.start, s.stop) for s, k in zip(slices, keep) if k])
    arrays = {k: getattr(ds, k)[idx] for k in KEYS}
    return Dataset(**arrays, attrs=dict(ds.attrs), path=ds.path)


def _bins(values: np.ndarray, n: int) -> np.ndarray:
    lo, hi = float(values.min()), float(values.max())
    if hi <= lo:
        return np.zeros(len(values), dtype=np.int64)
    return np.minimum(((values - lo) / (hi - lo) * n).astype(np.int64), n - 1)


def filter_trajectory(costs: np.ndarray, rets: np.ndarray, cbins: int, rbins: int, max_npb: int, min_npb: int,
                      rng: np.random.Generator) -> np.ndarray:
    """Keep-mask over episodes: subsample bins above max_npb, drop bins with <= min_npb episodes."""
    cell = _bins(costs, cbins) * rbins + _bins(rets, rbins)
    keep = np.zeros(len(costs), dtype=bool)
    for c in np.unique(cell):
        members = np.flatnonzero(cell == c)
        if len(members) <= min_npb:
            continue
        if len(members) > max_npb:
            members = rng.choice(members, size=max_npb, replace=False)
        keep[members] = True
    return keep


def apply(ds: Dataset, task_id: str, options: dict, cost_limit: float | None = None) -> Dataset:
    """Apply the named filters of ``options`` (unknown names fail, listing the valid ones)."""
    check_options(options)
    spec = tasks.get(task_id)
    rng = np.random.Generator(np.random.PCG64(seed=1234))
    out = ds
    if "density" in options and options["density"] < 1.0:
        d = float(options["density"])
        table = DENSITY.get(spec.dsrl_id, {})
        if d not in table:
            raise DatasetError(f"DSRL has no density {d} setting for {spec.dsrl_id}; available: "
                               f"{sorted(table) or 'none'}")
        rbins, max_npb = table[d]
        slices, rets, costs = _episodes(out)
        out = _keep(out, slices, filter_trajectory(costs, rets, DENSITY_CBINS, rbins, max_npb, DENSITY_MIN_NPB, rng),
                    f"density={d}")
    for region in options.get("inpaint_ranges", []) or []:
        cmin, cmax, rmin, rmax = map(float, region)
        slices, rets, costs = _episodes(out)
        inside = (costs >= cmin) & (costs <= cmax) & (rets >= rmin) & (rets <= rmax)
        out = _keep(out, slices, ~inside, f"inpaint_ranges={region}")
    if options.get("epsilon"):
        if cost_limit is None:
            raise DatasetError("the epsilon filter needs the cost limit")
        eps = float(options["epsilon"])
        slices, rets, costs = _episodes(out)
        safe = costs <= cost_limit
        if eps > 0 and safe.any():
            drop = safe & (rets >= rets[safe].max() - eps)
        elif eps < 0 and (~safe).any():
            drop = ~safe & (rets >= rets[~safe].max() + eps)
        else:
            drop = np.zeros(len(rets), dtype=bool)
        out = _keep(out, slices, ~drop, f"epsilon={eps}")
    if options.get("outliers_percent"):
        if cost_limit is None:
            raise DatasetError("the outliers_percent filter needs the cost limit")
        slices, rets, costs = _episodes(out)
        arrays = {k: getattr(out, k).copy() for k in KEYS}
        n = max(int(len(slices) * float(options["outliers_percent"])), 1)
        pool = np.flatnonzero((costs >= (spec.cost_max or 0) / 2) & (rets >= (spec.reward_max or 0) / 2))
        for i in rng.choice(pool, size=min(n, len(pool)), replace=False) if len(pool) else []:
            s = slices[i]
            length = s.stop - s.start
            k = int(rng.integers(0, max(1, int(np.ceil(cost_limit)))))  # a cost below the limit
            new_cost = np.zeros(length, dtype=np.float32)
            new_cost[rng.choice(length, size=min(k, length), replace=False)] = 1.0
            arrays["costs"][s] = new_cost
            arrays["rewards"][s] *= 1.5
        out = Dataset(**arrays, attrs=dict(out.attrs), path=out.path)
    if options.get("noise_scale"):
        arrays = {k: getattr(out, k).copy() for k in KEYS}
        std = arrays["observations"].std(0)
        scale = float(options["noise_scale"]) * std
        arrays["observations"] += rng.normal(0.0, 1.0, arrays["observations"].shape).astype(np.float32) * scale
        arrays["next_observations"] += rng.normal(0.0, 1.0, arrays["next_observations"].shape).astype(np.float32) * scale
        out = Dataset(**arrays, attrs=dict(out.attrs), path=out.path)
    return out
