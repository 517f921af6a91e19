"""Algorithm registry: name -> class, built-ins and plugins alike; unknown names suggest the closest.

Built-ins are listed in ``BUILTINS`` ("module:Class", imported lazily). A plugin is an installed
distribution that declares an entry point in the ``o3bench.algorithms`` group (``name =
"package.module:Class"``; ``o3bench new-algorithm NAME`` writes one): entry points live in the
installed metadata, so spawned workers and Ray tasks find the same registry as the driver. A
plugin that fails to import, is not an ``Algorithm``, disagrees with its entry point's name or
shadows a built-in is reported (``broken()``, ``o3bench algorithms``) and never breaks the others.
The description is the class's ``description``.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from o3bench.algorithms.base import Algorithm, BudgetState, TaskContext, config_hash, config_help, make_config
from o3bench.tasks.spec import closest

ENTRY_POINT_GROUP = "o3bench.algorithms"

BUILTINS: dict[str, str] = {
    "o3srl": "o3bench.algorithms.o3srl:O3SRL",
    "fixed_lambda": "o3bench.algorithms.o3srl:FixedLambda",
    "bc_all": "o3bench.algorithms.bc:BCAll",
    "bc_safe": "o3bench.algorithms.bc:BCSafe",
    "bcq_lag": "o3bench.algorithms.bcq_lag:BCQLag",
    "fisor": "o3bench.algorithms.fisor:FISOR",
    "ccac": "o3bench.algorithms.ccac:CCAC",
    "caps": "o3bench.algorithms.caps:CAPS",
    "caps_sac": "o3bench.algorithms.caps:CAPSSAC",
    "le2019": "o3bench.algorithms.le2019:Le2019",
}


class UnknownAlgorithmError(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


class BrokenPluginError(UnknownAlgorithmError):
    """A plugin is installed under this name but cannot be used; the message says why."""


def _load(target: str) -> type:
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def _plugin_targets() -> dict[str, str]:
    """Installed entry points of the group, name -> "module:Class" (first distribution wins)."""
    found: dict[str, str] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, ep.value)
    return found


_plugins: dict[str, type[Algorithm]] | None = None
_broken: dict[str, str] = {}


def _scan_plugins() -> dict[str, type[Algorithm]]:
    """Import every plugin once per process; a failing one goes to ``_broken`` with its reason."""
    global _plugins
    if _plugins is None:
        loaded: dict[str, type[Algorithm]] = {}
        for name, target in _plugin_targets().items():
            try:
                if name in BUILTINS:
                    raise ValueError(f"it shadows the built-in {name!r}; rename its entry point")
                cls = _load(target)
                if not (isinstance(cls, type) and issubclass(cls, Algorithm)):
                    raise TypeError(f"{target} is not a subclass of o3bench.algorithms.base.Algorithm")
                if getattr(cls, "name", None) != name:
                    raise ValueError(f"{target}.name is {getattr(cls, 'name', None)!r}, its entry point says {name!r}")
                loaded[name] = cls
            except Exception as e:  # a broken plugin is reported, never fatal to the others
                _broken[name] = f"plugin {name!r} ({target}): {type(e).__name__}: {e}"
        _plugins = loaded
    return _plugins


def get(name: str) -> type[Algorithm]:
    """The class registered as ``name``."""
    if name in BUILTINS:
        return _load(BUILTINS[name])
    plugins = _scan_plugins()
    if name in plugins:
        return plugins[name]
    if name in _broken:
        raise BrokenPluginError(_broken[name])
    raise UnknownAlgorithmError(f"unknown algorithm {name!r}: {closest(name, names())}")


def names() -> list[str]:
    """Every usable algorithm: the built-ins, then installed plugins by name."""
    return list(BUILTINS) + sorted(_scan_plugins())


def builtin_names() -> list[str]:
    return list(BUILTINS)


def broken() -> dict[str, str]:
    """Plugins that are installed but unusable, name -> the reason."""
    _scan_plugins()
    return dict(_broken)


def description(name: str) -> str:
    return getattr(get(name), "description", "")


__all__ = ["get", "names", "builtin_names", "broken", "description", "BUILTINS", "ENTRY_POINT_GROUP", "Algorithm",
           "TaskContext", "BudgetState", "make_config", "config_hash", "config_help", "UnknownAlgorithmError",
           "BrokenPluginError"]
