"""Shipped reward programs, written in the contract: `<task>_stock.py` (the stock Brax/Gym reward, by the
task's author) and `<task>_paper.py` (the paper's Appendix D reward for the task). Every shipped program
must pass `shared.rewards.check.check_source` (tests/rewards verify it)."""

from __future__ import annotations

from importlib import resources

VARIANTS = ("stock", "paper")


def shipped_source(task: str, variant: str) -> str:
    """The source of shared/rewards/programs/<task>_<variant>.py."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown reward variant {variant!r}; choose one of: {', '.join(VARIANTS)}")
    path = resources.files(__name__).joinpath(f"{task}_{variant}.py")
    if not path.is_file():
        raise FileNotFoundError(f"no shipped {variant} reward for task {task!r} (expected {task}_{variant}.py)")
    return path.read_text()


def shipped_programs() -> list[tuple[str, str]]:
    """(task, variant) of every shipped program file present."""
    from shared.tasks import TASK_NAMES

    root = resources.files(__name__)
    return [(t, v) for t in TASK_NAMES for v in VARIANTS if root.joinpath(f"{t}_{v}.py").is_file()]
