"""Suites: presets of tasks x algorithms x cost limits x seeds, stored as TOML data files."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

SUITE_DIR = Path(__file__).parent / "suites"


@dataclass
class Suite:
    name: str
    tasks: list[str]
    algorithms: list[str]
    cost_limits: list[float]
    seeds: list[int]
    episodes: int = 20
    dataset: str | dict[str, str] = "quick"  # one source for all tasks, or {task: source}
    dataset_seed: int = 0
    dataset_filters: dict = field(default_factory=dict)  # DSRL post-processing, e.g. {density = 0.5}
    checkpoint_every: int = 1000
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


def available() -> list[str]:
    return sorted(p.stem for p in SUITE_DIR.glob("*.toml"))


def load(name_or_path: str) -> Suite:
    path = Path(name_or_path)
    if not path.suffix:
        path = SUITE_DIR / f"{name_or_path}.toml"
    if not path.exists():
        from tasks.spec import closest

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
    suite = Suite(**raw)
    suite.cost_limits = [float(c) for c in suite.cost_limits]
    return suite
