"""What a trainer returns for one job (light: no JAX, no Ray)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

from services.trainer_worker.result import CandidateResult

Status = Literal["ok", "rejected", "failed", "timeout"]


class PartialTraining(BaseModel):
    """A job stopped at its `stop_at_steps` (a successive-halving rung): how far it trained and S there. Its
    checkpoint stays in the artifact folder, so the same job without `stop_at_steps` continues from it."""

    model_config = ConfigDict(extra="forbid")

    epoch: int  # evaluation intervals trained
    env_steps: int
    s: float  # S of the protocol's final stochastic run, from the parameters at the stop
    s_3d: float | None = None
    curve: list[dict] = []  # {steps, eval_reward, s} per curve point so far


class PoolResult(BaseModel):
    """The outcome of one job. `ok` carries the result (or, for a job stopped at its `stop_at_steps`, `partial`);
    every other status says why in `error`."""

    model_config = ConfigDict(extra="forbid")

    candidate_id: str
    status: Status
    attempts: int
    artifact_dir: str
    result: CandidateResult | None = None
    partial: PartialTraining | None = None
    error: str | None = None
    # For `rejected`: which input was refused (design, reward, hyperparameters, task) and its issues.
    rejected_part: str | None = None
    issues: list[dict] = []
    # The worker that produced the outcome (a trainer's WorkerStatus.id: "batched-0", "ray-3", ...);
    # None where no worker took the job (e.g. no actor could be placed).
    worker: str | None = None
