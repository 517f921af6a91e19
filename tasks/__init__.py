"""o3bench tasks: the registry, native environments and DSRL-format datasets.

    >>> import tasks
    >>> env = tasks.make("BallRun")       # a gymnasium 1.x env; info["cost"] every step
    >>> spec = tasks.get("BallRun")       # its TaskSpec (T, dims, reference returns, limits)
"""

from __future__ import annotations

import gymnasium as gym

from o3bench.tasks.spec import SPECS, TaskSpec, closest, normalized_cost

__all__ = ["TaskSpec", "get", "make", "all_specs", "normalized_cost", "UnknownTaskError"]


class UnknownTaskError(KeyError):
    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


def get(task_id: str) -> TaskSpec:
    """The spec of a task by id (``BallRun``) or gymnasium/DSRL id; unknown ids suggest the closest."""
    if task_id in SPECS:
        return SPECS[task_id]
    for spec in SPECS.values():
        if task_id in (spec.gym_id, spec.dsrl_id):
            return spec
    raise UnknownTaskError(f"unknown task {task_id!r}: {closest(task_id, list(SPECS))}")


def all_specs() -> list[TaskSpec]:
    return list(SPECS.values())


def _register() -> None:
    for spec in SPECS.values():
        if spec.runnable and spec.gym_id not in gym.registry:
            gym.register(
                id=spec.gym_id,
                entry_point=spec.entry_point,
                max_episode_steps=spec.episode_len,
                kwargs=dict(spec.env_kwargs),
            )


def make(task_id: str, **kwargs) -> gym.Env:
    """A gymnasium env for the task, time-limited at its episode length T."""
    spec = get(task_id)
    if not spec.runnable:
        runnable = [s.id for s in SPECS.values() if s.runnable]
        raise NotImplementedError(
            f"task {spec.id!r} is in the registry but has no native environment yet; runnable now: {', '.join(runnable)}"
        )
    return gym.make(spec.gym_id, **kwargs)


_register()
