"""The five locomotion tasks, by name.

Light on purpose: the names (and the UnknownTask error) import nothing heavy, so a command line can
refuse a misspelt task before JAX loads; the Task classes (shared.tasks.base, JAX) load on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from shared.tasks.base import MetricSpec, ObsField, PhysicsSettings, Task

_BASE_NAMES = ("MetricSpec", "ObsField", "PhysicsSettings", "Task")


def __getattr__(name: str):
    if name in _BASE_NAMES:
        from shared.tasks import base

        return getattr(base, name)
    raise AttributeError(f"module 'shared.tasks' has no attribute {name!r}")


_REGISTRY: dict[str, Task] = {}


class UnknownTask(KeyError):
    def __init__(self, name: str):
        super().__init__(name)
        self.name = name

    def __str__(self) -> str:
        return f"unknown task {self.name!r}; choose one of: {', '.join(TASK_NAMES)}"


TASK_NAMES = ("ant", "half_cheetah", "hopper", "swimmer", "walker2d")


def get_task(name: str) -> Task:
    """The Task called `name` (modules are imported on first use)."""
    if name not in TASK_NAMES:
        raise UnknownTask(name)
    if name not in _REGISTRY:
        import importlib

        module = importlib.import_module(f"shared.tasks.{name}")
        _REGISTRY[name] = getattr(module, name.upper())
    return _REGISTRY[name]


def all_tasks() -> list[Task]:
    return [get_task(n) for n in TASK_NAMES]


__all__ = ["MetricSpec", "ObsField", "PhysicsSettings", "Task", "TASK_NAMES", "UnknownTask", "all_tasks", "get_task"]
