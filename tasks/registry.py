"""Tasks register by string entry point, so nothing imports a simulator until a task is made."""

from __future__ import annotations

import importlib

from tasks.base import Task
from tasks.errors import TaskCheckError, UnknownTaskError

_registry: dict[str, str] = {}


def register(task_id: str, entry_point: str) -> None:
    """Register `entry_point` ("package.module:Factory") under `task_id`; Factory() returns a Task."""
    if ":" not in entry_point:
        raise ValueError(f"entry point {entry_point!r} must look like 'package.module:Factory'")
    _registry[task_id] = entry_point


def registered() -> list[str]:
    return sorted(_registry)


def make(task_id: str) -> Task:
    """Import and build the task registered under `task_id`."""
    try:
        entry_point = _registry[task_id]
    except KeyError:
        known = ", ".join(registered()) or "none"
        raise UnknownTaskError(f"unknown task {task_id!r}; registered tasks: {known}") from None
    module_name, _, attr = entry_point.partition(":")
    factory = getattr(importlib.import_module(module_name), attr)
    task = factory()
    if not isinstance(task, Task):
        raise TaskCheckError(
            f"{entry_point} did not build a Task (needs spec, root, make_env, evaluate_policy)"
        )
    return task
