"""What a user asks for: the run specification (the fields of `d2c run` and `POST /api/runs`)."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.orchestrator.engine.selection import Selection
from shared.physics import DEFAULT_PHYSICS, PHYSICS_HELP, check_physics
from shared.robustness import ProfileError, profile_for, profile_names
from shared.tasks import TASK_NAMES


class Method(StrEnum):
    """D2C, its ablations and the paper's baselines."""

    D2C = "d2c"
    ZERO_SHOT = "zero_shot"
    SINGLE_AGENT = "single_agent"
    THESIS_ONLY = "thesis_only"
    NO_JUDGES = "no_judges"
    EUREKA = "eureka"
    BO = "bo"
    ROBOMORE = "robomore"
    DEFAULT = "default"


class RunSpec(BaseModel):
    """One search: a method on a task with its budgets. Defaults are the paper's (80 candidates).

    The one definition of a run's fields and their bounds: `d2c run`'s flags, `POST /api/runs`
    (api/models.py RunCreate is this model) and experiment specs all validate through it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    task: str
    method: Method = Method.D2C
    rounds: Annotated[int, Field(ge=1, le=100)] = 5
    designs: Annotated[int, Field(ge=1, le=64, description="N_m: synthesis designs per round")] = 4
    rewards: Annotated[int, Field(ge=1, le=64, description="N_r: reward programs per design")] = 4
    budget: str = Field("paper", description="training budget profile: smoke or paper")
    llm: str = Field("offline", min_length=1, max_length=200,
                     pattern=r"^(offline|[A-Za-z0-9_.-]+/\S+|(gpt-|o1|o3|o4|chatgpt-|claude-)\S*)$",
                     description="a litellm model string '<provider>/<model>' (bare names only where litellm "
                                 "routes them: gpt-*, o1*, o3*, o4*, claude-*), or 'offline'")
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0
    top_k: Annotated[int, Field(ge=1, le=50, description="archive entries in the digest")] = 5
    design_repairs: Annotated[int, Field(ge=0, le=5)] = 2
    reward_repairs: Annotated[int, Field(ge=0, le=5)] = 2
    select: Selection = Field(Selection.S, description="the round's winner: s (argmax S, the paper's), robust "
                                                       "(argmax S_p10) or pareto (over S, robustness, efficiency)")
    robustness: str = Field("default", description="the perturbation profile of the robustness evaluation "
                                                   "(shared/robustness.py): default, off or a profile name",
                            json_schema_extra={"enum": profile_names()})  # the schema names every accepted value
    schedule: Literal["full", "halving"] = Field(
        "full", description="training schedule of a round's candidates: full (the paper: every candidate gets the "
                            "whole budget) or halving (successive halving: all to budget/eta^rungs, the top 1/eta "
                            "continue, ...; the round's winner always reaches the full budget)")
    halving_eta: Annotated[int, Field(ge=2, le=8, description="successive halving: keep the top 1/eta per rung")] = 2
    halving_rungs: Annotated[int, Field(ge=1, le=6, description="successive halving: rungs before the full "
                                                                "budget (budget/eta^rungs ... budget/eta)")] = 2
    physics: str = Field(DEFAULT_PHYSICS, description=PHYSICS_HELP)

    @field_validator("task")
    @classmethod
    def _known_task(cls, value: str) -> str:
        if value not in TASK_NAMES:
            raise ValueError(f"unknown task {value!r}; choose one of: {', '.join(TASK_NAMES)}")
        return value

    @field_validator("physics")
    @classmethod
    def _known_physics(cls, value: str) -> str:
        return check_physics(value)

    @field_validator("budget")
    @classmethod
    def _known_budget(cls, value: str) -> str:
        if value not in ("smoke", "paper"):
            raise ValueError(f"unknown budget {value!r}; choose smoke or paper")
        return value

    @model_validator(mode="after")
    def _robustness_profile(self):
        if self.task in TASK_NAMES:
            try:
                profile = profile_for(self.task, self.robustness)
            except ProfileError as exc:
                raise ValueError(str(exc)) from None
            if profile is None and self.select is not Selection.S:
                raise ValueError(f"select = {self.select.value} needs the robustness evaluation, but robustness = "
                                 "'off'; choose a profile or select = s")
        return self

    @property
    def candidates_per_round(self) -> int:
        return self.designs * self.rewards
