"""Progress events of a training, light on purpose: the trainer's caller (the API server, a driver of
the Ray cluster) receives them from a trainer process and must not import JAX to read them.

A candidate goes through compiling → training → evaluating → writing → done. `elapsed_s` runs from
the start of the trainer's work on the request; `steps` are environment steps taken so far (0 until
the trainer can tell: a batched program reports them when it returns, or at its segment boundaries);
`cache_hit` is set once the program is ready: True when the persistent compilation cache (or this
process's own cache) served it, False when XLA compiled it, None when the trainer cannot tell.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from pydantic import BaseModel

Phase = Literal["compiling", "training", "evaluating", "writing", "done"]
PHASES: tuple[Phase, ...] = ("compiling", "training", "evaluating", "writing", "done")


class ProgressEvent(BaseModel):
    candidate_id: str
    phase: Phase
    steps: int
    total_steps: int
    elapsed_s: float
    steps_per_second: float | None = None
    cache_hit: bool | None = None
    # The curve point at `steps` (segmented training: after every segment): evaluation reward and S.
    eval_reward: float | None = None
    s: float | None = None

    @property
    def eta_s(self) -> float | None:
        """Seconds of training left at the current rate (None: no rate yet, or not training)."""
        if self.phase != "training" or not self.steps_per_second or self.steps <= 0:
            return None
        return max(self.total_steps - self.steps, 0) / self.steps_per_second


ProgressFn = Callable[[ProgressEvent], None]


class RateTracker:
    """Fills in `steps_per_second` where a trainer reports steps without a rate (a segmented program reports
    its steps after each segment): the steps since the candidate's training began over the time since."""

    def __init__(self) -> None:
        self._start: dict[str, tuple[float, int]] = {}  # candidate id -> (elapsed_s, steps) when training began

    def __call__(self, event: ProgressEvent) -> ProgressEvent:
        if event.phase != "training":
            return event
        start = self._start.setdefault(event.candidate_id, (event.elapsed_s, event.steps))
        if event.steps_per_second is not None:
            return event
        seconds, steps = event.elapsed_s - start[0], event.steps - start[1]
        if seconds <= 0 or steps <= 0:
            return event
        return event.model_copy(update={"steps_per_second": steps / seconds})
