"""Suites: presets of tasks x algorithms x cost limits x seeds, stored as TOML data files."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

SUITE_DIR = Path(__file__).parent / "suites"
# Evaluation seeds are 1e9 + seed * 1e4 + episode: seeds below 1e5 keep them apart from every
# training seed, and at most 1e4 episodes keep one seed's episodes apart from the next seed's.
MAX_SEED = 99_999
MAX_EPISODES = 10_000


def seed_problem(seeds: list[int]) -> str | None:
    """Why these training seeds cannot run, or None."""
    bad = [s for s in seeds if not 0 <= s <= MAX_SEED]
    if bad:
        return (f"seeds must be in 0..{MAX_SEED} (evaluation seeds are derived from them and never meet a "
                f"training seed), got {bad[0]}")
    if len(set(seeds)) != len(seeds):
        return "seeds must not repeat a value"
    return None


@dataclass
class Suite:
    name: str
    tasks: list[str]
    algorithms: list[str]
    cost_limits: list[float]
    seeds: list[int]
    episodes: int = 20
    # Evaluation episodes stepped together (``o3bench run --eval-batch`` overrides it); 1 is the
    # sequential evaluator. A batch pays off where an action is dear (FISOR's denoising, CAPS's heads).
    eval_batch: int = 1
    # The gradient steps' arithmetic: float32, or bf16 autocast (bench.devices.training_precision);
    # `o3bench run --precision` overrides it.
    precision: str = "float32"
    dataset: str | dict[str, str] = "quick"  # one source for all tasks, or {task: source}
    dataset_seed: int = 0
    dataset_filters: dict = field(default_factory=dict)  # DSRL post-processing, e.g. {density = 0.5}
    checkpoint_every: int = 1000
    metrics_every: int = 0  # learning-curve interval in gradient steps; 0: about 100 points (bench.curves)
    description: str = ""
    algorithm_config: dict[str, dict] = field(default_factory=dict)
    # Named variants: [variants.lambda_arm_2] algorithm = "fixed_lambda", fixed_arm = 2; list the name in
    # `algorithms` to run that algorithm with those options under that name.
    variants: dict[str, dict] = field(default_factory=dict)

    def resolve(self, name: str) -> tuple[str, dict, str | None]:
        """(registry algorithm, option overrides, variant name or None) for an entry of `algorithms`."""
        if name in self.variants:
            options = dict(self.variants[name])
            if "algorithm" not in options:
                raise ValueError(f"suite {self.name}: variant {name!r} needs an `algorithm = \"...\"` key")
            algo = options.pop("algorithm")
            return algo, {**self.algorithm_config.get(algo, {}), **self.algorithm_config.get(name, {}), **options}, name
        return name, dict(self.algorithm_config.get(name, {})), None


SUITE_ENTRY_POINTS = "o3bench.suites"


def plugin_suites() -> dict[str, Path]:
    """Suites of installed packages: each entry point of the ``o3bench.suites`` group names a
    folder of suite files (``pkg:SUITES_DIR``, a path); a built-in name is never shadowed, and an
    entry point that fails to load is skipped (``o3bench algorithms`` reports broken algorithm
    plugins; a broken suite plugin just contributes no suite)."""
    from importlib.metadata import entry_points

    found: dict[str, Path] = {}
    for ep in entry_points(group=SUITE_ENTRY_POINTS):
        try:
            folder = Path(ep.load())
        except Exception:  # noqa: BLE001  (a plugin's fault must not stop a run of built-in suites)
            continue
        for p in sorted(folder.glob("*.toml")):
            if not (SUITE_DIR / p.name).exists():
                found.setdefault(p.stem, p)
    return found


def available() -> list[str]:
    return sorted({p.stem for p in SUITE_DIR.glob("*.toml")} | set(plugin_suites()))


def load(name_or_path: str) -> Suite:
    path = Path(name_or_path)
    if not path.suffix:
        path = SUITE_DIR / f"{name_or_path}.toml"
        if not path.exists():
            path = plugin_suites().get(name_or_path, path)
    if not path.exists():
        from o3bench.tasks.spec import closest

        raise FileNotFoundError(f"unknown suite {name_or_path!r}: {closest(name_or_path, available())} "
                                f"(or pass the path of a .toml file)")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"suite file {path}: {e}") from e
    known = set(Suite.__dataclass_fields__)
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ValueError(f"suite file {path}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(known))}")
    raw.setdefault("name", path.stem)
    missing = [k for k in ("tasks", "algorithms", "cost_limits", "seeds") if k not in raw]
    if missing:
        raise ValueError(f"suite file {path}: missing key(s) {', '.join(missing)}")
    check_types(raw, path)
    suite = Suite(**raw)
    suite.cost_limits = [float(c) for c in suite.cost_limits]
    return suite


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_types(raw: dict, path: Path) -> None:
    """Refuse a suite whose values have the wrong shape before anything runs: a string where a list
    belongs would otherwise be iterated by character (cost_limits = "10" ran limits 1 and 0); names
    that match no task, algorithm or variant would be ignored silently."""
    from o3bench import algorithms
    from o3bench import tasks
    from o3bench.tasks.datasets import filters as dataset_filters
    from o3bench.tasks.spec import closest

    def fail(msg: str) -> None:
        raise ValueError(f"suite file {path}: {msg}")

    for key, ok, kind, example in (
            ("tasks", lambda v: isinstance(v, str), "task names", '["BallRun"]'),
            ("algorithms", lambda v: isinstance(v, str), "algorithm or variant names", '["o3srl"]'),
            ("cost_limits", _number, "numbers", "[10, 20]"),
            ("seeds", lambda v: isinstance(v, int) and not isinstance(v, bool), "whole numbers", "[10, 20]")):
        value = raw[key]
        if not isinstance(value, list) or not value or not all(ok(v) for v in value):
            fail(f"{key} must be a non-empty list of {kind}, e.g. {key} = {example}, got {value!r}")
    if len(set(raw["seeds"])) != len(raw["seeds"]) or len(set(raw["cost_limits"])) != len(raw["cost_limits"]):
        fail("seeds and cost_limits must not repeat a value")
    if problem := seed_problem(raw["seeds"]):
        fail(problem)
    if any(not math.isfinite(k) or k < 0 for k in raw["cost_limits"]):
        fail(f"cost_limits must be finite and >= 0, got {raw['cost_limits']}")
    for key, minimum, maximum in (("episodes", 1, MAX_EPISODES), ("eval_batch", 1, None), ("checkpoint_every", 1, None),
                                  ("metrics_every", 0, None)):
        if key in raw and (not isinstance(raw[key], int) or isinstance(raw[key], bool) or raw[key] < minimum
                           or (maximum is not None and raw[key] > maximum)):
            fail(f"{key} must be a whole number >= {minimum}" + (f" and <= {maximum}" if maximum else "")
                 + f", got {raw[key]!r}")
    if "dataset_seed" in raw:
        from o3bench.tasks.datasets.builder import dataset_seed_problem

        if problem := dataset_seed_problem(raw["dataset_seed"]):
            fail(problem.replace("a dataset seed", "dataset_seed", 1))
    for key in ("description", "name"):
        if key in raw and not isinstance(raw[key], str):
            fail(f"{key} must be a string, got {raw[key]!r}")
    from o3bench.bench.devices import check_precision

    if "precision" in raw:
        try:
            check_precision(raw["precision"])
        except ValueError as e:
            fail(str(e))
    for key in ("dataset_filters", "algorithm_config", "variants"):
        if key in raw and not isinstance(raw[key], dict):
            fail(f"{key} must be a table, got {raw[key]!r}")
    try:
        dataset_filters.check_options(raw.get("dataset_filters", {}))
    except ValueError as e:
        fail(str(e))
    dataset = raw.get("dataset", "quick")
    if isinstance(dataset, dict):
        for task, source in dataset.items():
            try:
                tasks.get(task)
            except KeyError as e:
                fail(f"[dataset] names {e}")
            if not isinstance(source, str):
                fail(f"[dataset] {task} must be a source name or path, got {source!r}")
    elif not isinstance(dataset, str):
        fail(f"dataset must be a source name, a path or a table of them per task, got {dataset!r}")
    variants = raw.get("variants", {})
    for name, options in variants.items():
        if not isinstance(options, dict):
            fail(f"[variants.{name}] must be a table of options")
    known = set(algorithms.names()) | set(variants)
    for name, options in raw.get("algorithm_config", {}).items():
        if name not in known:
            fail(f"[algorithm_config.{name}] names no algorithm or variant: {closest(name, sorted(known))}")
        if not isinstance(options, dict):
            fail(f"[algorithm_config.{name}] must be a table of options")
