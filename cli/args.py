"""Argument parsing shared by the command groups."""

from __future__ import annotations

import json
import sys

from cli.main import UsageError


def parse_params(text: str) -> list[float]:
    """`--params` JSON: a list of numbers. Anything else is a usage error naming what was wrong."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UsageError(f"--params is not valid JSON ({exc.msg} at character {exc.pos}): {text[:60]!r}") from None
    if not isinstance(value, list):
        raise UsageError(f"--params must be a JSON list of numbers, got {type(value).__name__}: {text[:60]!r}")
    for i, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, int | float):
            raise UsageError(f"--params item {i + 1} must be a number, got {json.dumps(item)[:40]}")
    return [float(v) for v in value]


def task_arg(name: str):
    from shared.tasks import UnknownTask, get_task

    try:
        return get_task(name)
    except UnknownTask as exc:
        raise UsageError(str(exc)) from None


def print_json(obj: object) -> None:
    sys.stdout.write(json.dumps(obj, allow_nan=False) + "\n")
