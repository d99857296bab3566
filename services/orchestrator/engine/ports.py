"""The engine's interfaces to the outside: the LLM, the trainers, the reward checks, storage.

The debate logic talks only to these, so it runs the same against the real gateway, Ray pool and
database as against the fakes of its tests.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from typing import Protocol

from pydantic import BaseModel, Field

from services.llm_gateway import LLMRequest, LLMResult
from services.trainer_worker.job import TrainingJob


class LLMPort(Protocol):
    def complete(self, request: LLMRequest) -> LLMResult: ...

    def complete_many(self, requests: Sequence[LLMRequest]) -> list[LLMResult]: ...


class TrainingOutcome(BaseModel):
    """What the engine needs back from one training: the score and the judges' metrics."""

    candidate_id: str
    ok: bool
    s: float | None = None
    s_3d: float | None = None
    metrics: dict[str, float] = Field(default_factory=dict)
    error: str | None = None
    attempts: int = 1
    artifact_dir: str | None = None
    worker: str | None = None  # the trainer that trained it (ray-3, batched-0, ...)
    program_call: str | None = None  # the compiled-program call it trained in (shared by its batch-mates)
    # Env steps trained. With `partial`, the job stopped at its `stop_at_steps` (a halving rung): `s` is S at
    # that point, not a full-budget S, and the trainer kept the candidate's checkpoint to continue it.
    env_steps: int | None = None
    partial: bool = False


class TrainerPort(Protocol):
    def train(self, jobs: Sequence[TrainingJob]) -> Iterator[TrainingOutcome]:
        """Train every job (in waves, as trainers free up); yield each outcome as it finishes."""
        ...


class RewardCheckPort(Protocol):
    def check(self, task: str, source: str) -> list[str] | None:
        """None when the program passed every layer, else the report text the repair prompt quotes."""
        ...


class StepStore(Protocol):
    """Every step's output, keyed by (run, step key), written before the engine moves on."""

    def get(self, run_id: str, key: str) -> dict | None: ...

    def put(self, run_id: str, key: str, payload: dict) -> None: ...

    def keys(self, run_id: str) -> Iterable[str]: ...
