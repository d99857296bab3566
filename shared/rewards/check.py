"""Run the layers in order, each failing fast: parse -> static allow-list -> dry run (child process)."""

from __future__ import annotations

import hashlib

from shared.rewards.contract import ContractShapes
from shared.rewards.dry_run import dry_run as run_dry_run
from shared.rewards.limits import CheckLimits
from shared.rewards.parse import parse_program
from shared.rewards.report import CheckReport, Kind, Stage
from shared.rewards.static import static_check
from shared.tasks.base import Task


def source_sha256(source: str) -> str:
    return hashlib.sha256(source.encode()).hexdigest()


def _task(task: Task | str) -> Task:
    if isinstance(task, str):
        from shared.tasks import get_task

        return get_task(task)
    return task


def check_static(source: str, task: Task | str, limits: CheckLimits | None = None) -> CheckReport:
    """Layers 1 and 2 only (no code runs). An ok report here is not enough to train on."""
    task = _task(task)
    limits = limits or CheckLimits()
    parsed = parse_program(source, limits)
    if isinstance(parsed, CheckReport):
        report = parsed
    else:
        report = static_check(parsed, ContractShapes.of(task), limits) or CheckReport(
            ok=True, stage=Stage.STATIC, kind=Kind.PASSED, message="the program passes the parse and static checks")
    return report.model_copy(update={"sha256": source_sha256(source), "task": task.name})


def check_source(source: str, task: Task | str, limits: CheckLimits | None = None, *,
                 dry_run: bool = True) -> CheckReport:
    """Every layer. `report.complete` is True only if the program passed all of them."""
    task = _task(task)
    limits = limits or CheckLimits()
    report = check_static(source, task, limits)
    if not report.ok or not dry_run:
        return report
    report = run_dry_run(source, task, limits)
    return report.model_copy(update={"sha256": source_sha256(source), "task": task.name})
