"""What one candidate training is: the job a trainer receives (imports neither JAX nor Brax)."""

from __future__ import annotations

import hashlib
import json
import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.trainer_worker.hyperparams import Budget, Hyperparams, resolve
from shared.physics import DEFAULT_PHYSICS, check_physics
from shared.rewards.report import CheckReport
from shared.robustness import OFF as OFF_PROFILE
from shared.robustness import PROFILES, ProfileError, profile_for

# Candidate ids name artifact folders and log lines: keep them to portable file-name characters.
CANDIDATE_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"
MAX_SEED = 2**31 - 1


class TrainingJob(BaseModel):
    """(task, design, reward program, budget, seed) → one trained, evaluated candidate in `artifact_dir`.

    The design is either a parameter vector of the task's design space (`params`) or a complete
    MJCF document (`xml`) of the task's topology; exactly one is given. `reward_source` is the text
    of a reward program (the contract's `compute_reward`); None means the task's stock reward.
    `reward_report` is the `shared.rewards` check report of exactly that source, if the caller
    has one; a non-shipped program without it is checked by the trainer before anything runs.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    candidate_id: Annotated[str, Field(pattern=CANDIDATE_ID_PATTERN)]
    task: str
    params: list[float] | None = None
    xml: str | None = None
    reward_source: str | None = None
    reward_report: CheckReport | None = None
    budget: Budget = Field(default_factory=Budget)
    seed: Annotated[int, Field(ge=0, le=MAX_SEED)] = 0
    artifact_dir: str
    # Per-candidate wall-clock limit for the pool (seconds); None: the pool's own limit.
    timeout_s: Annotated[float, Field(gt=0)] | None = None
    # The perturbation profile of the robustness evaluation (shared/robustness.py): "default" (the task's),
    # "off", or a profile name. Off unless asked for, so a bare job trains as before; every run's jobs carry
    # the run's profile (RunSpec.robustness, "default" unless the run says otherwise).
    robustness: str = OFF_PROFILE
    # Successive halving: train only until this many env steps (rounded up to the next evaluation
    # boundary), keep the training state's checkpoint and report S there; a later job without it (same
    # fingerprint) continues from the checkpoint to the full budget. None: the full budget.
    stop_at_steps: Annotated[int, Field(ge=1)] | None = None
    # The physics profile a parameter design is built under (shared.physics); an `xml` design carries its own.
    physics: str = DEFAULT_PHYSICS

    @field_validator("physics")
    @classmethod
    def _known_physics(cls, v: str) -> str:
        return check_physics(v)

    @field_validator("params")
    @classmethod
    def _finite(cls, v: list[float] | None) -> list[float] | None:
        if v is not None:
            for i, x in enumerate(v):
                if not math.isfinite(x):
                    raise ValueError(f"params item {i + 1} must be finite, got {x}")
        return v

    @model_validator(mode="after")
    def _one_design(self):
        if (self.params is None) == (self.xml is None):
            raise ValueError("give the design as exactly one of `params` (the task's parameter vector) or `xml` "
                             f"(an MJCF document); got {'both' if self.params is not None else 'neither'}")
        return self

    @model_validator(mode="after")
    def _known_profile(self):
        try:
            if self.task in PROFILES:  # an unknown task is the trainer's rejection to name (CandidateRejected)
                profile_for(self.task, self.robustness)
        except ProfileError as exc:
            raise ValueError(str(exc)) from None
        return self

    def robustness_profile(self):
        """The resolved PerturbationProfile (None: off)."""
        return profile_for(self.task, self.robustness)

    @model_validator(mode="after")
    def _report_matches(self):
        r = self.reward_report
        if r is not None:
            if self.reward_source is None:
                raise ValueError("reward_report given without reward_source (the stock reward needs no report)")
            digest = hashlib.sha256(self.reward_source.encode()).hexdigest()
            if r.sha256 != digest or r.task != self.task:
                raise ValueError(f"reward_report is for other code (sha256 {r.sha256[:12] or 'none'}, task "
                                 f"{r.task or 'none'}); this job's reward has sha256 {digest[:12]}, task {self.task}")
        return self

    def hyperparams(self) -> Hyperparams:
        return resolve(self.task, self.budget)

    def fingerprint(self) -> str:
        """sha256 of everything that determines the result (not the id, folder, timeout or stop_at_steps: a job
        stopped early and continued trains to the same result as one trained straight through)."""
        payload = {
            "task": self.task,
            "params": self.params,
            "xml": self.xml,
            "reward_source": self.reward_source,
            "hyperparams": self.hyperparams().model_dump(),
            "seed": self.seed,
            "physics": self.physics,
        }
        profile = self.robustness_profile()
        # Absent when off, so a job without the evaluation keeps its earlier fingerprint.
        if profile is not None:
            payload["robustness"] = profile.key
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()
