"""Progress events of a training, light on purpose: the trainer's caller (the API server, a driver of
the Ray cluster) receives them from a trainer process and must not import JAX to read them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from pydantic import BaseModel

Phase = Literal["compiling", "training", "evaluating", "writing", "done"]


class ProgressEvent(BaseModel):
    candidate_id: str
    phase: Phase
    steps: int
    total_steps: int
    elapsed_s: float
    steps_per_second: float | None = None
    # The curve point at `steps` (segmented training: after every segment): evaluation reward and S.
    eval_reward: float | None = None
    s: float | None = None


ProgressFn = Callable[[ProgressEvent], None]
