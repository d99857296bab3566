"""What goes into a trainer process (or a Ray trainer actor) and what comes back, as pydantic models.

One request trains a list of jobs; the trainer answers with a stream of messages, one JSON object a
line on the trainer process's pipe, one object per yield of a Ray actor's streaming call:

- `batch`: the trainer took these candidates and trains them now (together: one program call of
  `width`; the local trainer: one candidate). The caller's time limit and `on_start` run from here.
- `progress`: a ProgressEvent of one candidate (compiling, training, evaluating, writing, done).
- `call`: what one program call cost: XLA compilations and persistent-cache loads, training seconds.
- `result`: one job's PoolResult. Every job of the request gets exactly one.
- `error`: the request failed outside any candidate (the trainer reports it, then `done`).
- `done`: the request is finished.

Light on purpose (no JAX): the caller's process parses these.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from services.trainer_worker.job import TrainingJob
from services.trainer_worker.pool_result import PoolResult
from services.trainer_worker.progress import ProgressEvent

TrainerKind = Literal["batched", "local"]


class TrainRequest(BaseModel):
    """Train `jobs`: `batched` groups them by (task, budget) into program calls of `width` candidates;
    `local` trains them one after another with train_candidate (brax's own PPO/SAC)."""

    model_config = ConfigDict(extra="forbid")

    kind: TrainerKind
    jobs: list[TrainingJob]
    width: Annotated[int, Field(ge=1)] | None = None
    eval_batch: Annotated[int, Field(ge=1)] | None = None
    compilation_cache_dir: str | None = None
    segmented: bool = False  # batched: checkpoint every segment (batched/segmented.py)
    cwd: str | None = None  # relative artifact folders are relative to the caller's working directory


class BatchStarted(BaseModel):
    type: Literal["batch"] = "batch"
    candidate_ids: list[str]
    width: int | None  # the program's width (padding included); None for train_candidate


class ProgressMessage(BaseModel):
    type: Literal["progress"] = "progress"
    event: ProgressEvent


class ProgramCall(BaseModel):
    """One program call (batched) or one train_candidate (local): what it cost."""

    type: Literal["call"] = "call"
    candidate_ids: list[str]
    width: int | None
    compiles: int
    cache_loads: int
    train_time_s: float  # batched: the call's compile + run seconds; local: the whole train_candidate


class ResultMessage(BaseModel):
    type: Literal["result"] = "result"
    result: PoolResult


class ErrorMessage(BaseModel):
    type: Literal["error"] = "error"
    message: str


class DoneMessage(BaseModel):
    type: Literal["done"] = "done"


Message = Annotated[BatchStarted | ProgressMessage | ProgramCall | ResultMessage | ErrorMessage | DoneMessage,
                    Field(discriminator="type")]
MESSAGE = TypeAdapter(Message)


def parse_message(text: str | bytes) -> Message:
    return MESSAGE.validate_json(text)
