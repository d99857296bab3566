"""The API's request and response models (the OpenAPI schema is generated from these)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from services.orchestrator.engine.spec import RunSpec
from services.orchestrator.llm_budget import LLMEstimate
from services.orchestrator.storage.states import CandidateState, RoundPhase, RunState
from shared.physics import PHYSICS_HELP
from shared.tasks import TASK_NAMES

TaskName = Literal[TASK_NAMES]  # type: ignore[valid-type]


class FieldError(BaseModel):
    field: str = Field(description="where the problem is, e.g. 'rounds' or 'query.limit'")
    value: Any = Field(default=None, description="the value that was refused")
    rule: str = Field(description="the rule it broke, e.g. 'greater_than_equal'")
    message: str


class ErrorBody(BaseModel):
    """Every 4xx/5xx answer: one sentence, plus the fields at fault for a validation error."""

    message: str
    errors: list[FieldError] = Field(default_factory=list)


class RunCreate(RunSpec):
    """A run's specification: the flags of `d2c run` (same names, same defaults, same bounds: it is the
    engine's RunSpec, with the task names spelled out for the schema)."""

    model_config = ConfigDict(extra="forbid", frozen=True, json_schema_extra={
        "examples": [{"task": "swimmer", "method": "d2c", "rounds": 2, "designs": 2, "rewards": 1,
                      "budget": "smoke", "llm": "offline", "seed": 0}],
        # RunSpec's cross-field rule, stated in the schema: selecting by robustness needs its evaluation.
        "if": {"properties": {"select": {"enum": ["robust", "pareto"]}}, "required": ["select"]},
        "then": {"properties": {"robustness": {"not": {"const": "off"}}}}})

    task: TaskName = Field(description="the robot task")
    budget: Literal["smoke", "paper"] = Field(default="paper", description="training budget profile")
    physics: Literal["reference", "fast"] = Field(default="reference", description=PHYSICS_HELP)


class Progress(BaseModel):
    round: int | None = Field(description="the round the run is in (None before it starts)")
    rounds: int
    phase: str | None = Field(description="thesis, antithesis, synthesis, critique, reward, training, judge, done")
    candidates_done: int
    candidates_failed: int
    candidate_budget: int = Field(description="candidates the method is allowed")
    fraction: float = Field(ge=0, le=1, description="candidates done / candidate budget")


class VideoOut(BaseModel):
    """The rendered evaluation episode of a trained candidate (rollout.mp4 + rollout.webp), or why there is none."""

    ok: bool
    error: str | None = Field(default=None, description="why rendering failed (the candidate itself did not)")
    video_url: str | None = Field(default=None, description="H.264 mp4")
    thumbnail_url: str | None = Field(default=None, description="small looping animated WebP")
    frames: int = 0
    width: int = 0
    height: int = 0
    fps: float = 0.0
    episode_steps: int = 0


class BestCandidate(BaseModel):
    candidate_id: str
    round: int
    s: float
    s_3d: float | None
    params: list[float]
    url: str
    s_std: float | None = Field(default=None, description="standard deviation of S over the evaluation episodes")
    s_untrained: float | None = Field(default=None, description="S of the same policy before training")
    near_untrained: bool | None = Field(default=None, description="S - S_untrained <= s_std: within noise of the "
                                                                  "untrained policy")
    video: VideoOut | None = Field(default=None, description="None: no video was attempted")


class WorkerRoundTraining(BaseModel):
    worker: str = Field(description="the trainer that took the candidates: ray-N, local-0, ...")
    candidates: int
    program_calls: int = Field(description="compiled-program calls (batches) it ran for the round")
    batch_widths: list[int] = Field(description="candidates per compiled program, padding included")
    compiles: int | None = Field(description="XLA compilations of its batches (0: the executable was reused); "
                                             "None where the trainer does not count them")


class RoundTraining(BaseModel):
    """How the round's candidates were trained: by whom, in how many compiled programs, how long it took."""

    candidates: int
    training_s: float | None = Field(description="from the first candidate taken to the last one finished")
    compiles: int | None = Field(description="XLA compilations in all (None where not counted)")
    workers: list[WorkerRoundTraining]


class RoundBest(BaseModel):
    round: int
    best_s: float | None = Field(description="the round winner's S")
    best_so_far: float | None = Field(description="the archive's best S after this round")
    winner_id: str | None
    phase: RoundPhase
    training: RoundTraining | None = Field(default=None, description="None before any candidate trained")


class LLMUsage(BaseModel):
    calls: int = Field(description="answered LLM calls, repairs and cache hits included")
    cache_hits: int
    failed_tries: int = Field(description="rate limits, server errors, timeouts, cache misses")
    tokens_in: int
    tokens_out: int
    cost_usd: float


class RunSummary(BaseModel):
    id: str
    state: RunState
    task: str
    method: str
    rounds: int
    designs: int
    rewards: int
    budget: str
    llm: str
    seed: int
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    progress: Progress
    best_s: float | None
    best_s_std: float | None = Field(default=None, description="the best candidate's std of S over its evaluation "
                                                               "episodes (lists only; the detail has `best`)")
    best_candidate_id: str | None
    error: str | None
    url: str


class TrainingProgress(BaseModel):
    """The latest progress event of one candidate (docs/api.md, "Progress events")."""

    round: int | None = None
    candidate_id: str
    phase: str
    elapsed_s: float
    steps: int
    total_steps: int
    steps_per_second: float | None = None
    eta_s: float | None = None
    cache_hit: bool | None = None
    at: datetime


class RunDetail(RunSummary):
    spec: dict[str, Any] = Field(description="the full run specification")
    physics: str = Field(description="the physics profile its candidates train under (reference or fast)")
    best: BestCandidate | None
    best_per_round: list[RoundBest]
    llm_usage: LLMUsage
    llm_estimate: LLMEstimate | None = Field(default=None, description="the run's estimated LLM use, made when it "
                                             "was created (None for runs created before estimates)")
    training_progress: list[TrainingProgress] = Field(
        default_factory=list, description="the latest progress of each candidate of the round training last")
    cancel_requested: bool
    executions: int = Field(description="how many times an executor has started (or resumed) it")
    version: int = Field(description="bumped on every change; the ETag follows it")
    links: dict[str, str]


class RunPage(BaseModel):
    items: list[RunSummary]
    total: int
    limit: int
    offset: int


class RobustnessOut(BaseModel):
    """The candidate's robustness evaluation (docs/evaluation.md "Robustness"), from its metrics."""

    s_mean: float = Field(description="mean S over the perturbed models")
    s_p10: float = Field(description="10th percentile of S over the perturbed models")
    robustness: float | None = Field(description="s_p10 / S; null when S <= 0")
    s_perturbed: list[float] = Field(description="S under each perturbed model, in the profile's order")
    efficiency: float = Field(description="net displacement per unit control energy (0 when it did not move)")


class CandidateSummary(BaseModel):
    id: str
    run_id: str
    round: int
    design_index: int
    reward_index: int
    state: CandidateState
    s: float | None = Field(description="S: Σ over the episode's steps of the torso's 2-D distance from the "
                                        "origin, mean over the stochastic evaluation episodes")
    s_std: float | None = Field(default=None, description="standard deviation of S over those episodes")
    s_untrained: float | None = Field(default=None, description="S of the policy before training (the curve's "
                                                                "first point)")
    near_untrained: bool | None = Field(default=None, description="S - S_untrained <= s_std: training did not "
                                                                  "beat the untrained policy beyond noise")
    s_3d: float | None
    params: list[float]
    reward_summary: str
    reward_is_stock: bool
    error: str | None
    attempts: int
    metrics: dict[str, float]
    url: str
    picture_url: str
    robustness: RobustnessOut | None = Field(None, description="null when the candidate has no robustness "
                                                               "evaluation (its run's profile was off)")


class Archive(BaseModel):
    run_id: str
    task: str
    parameter_names: list[str]
    parameter_bounds: list[tuple[float, float]] = Field(default_factory=list,
                                                        description="[low, high] of each design parameter")
    best_candidate_id: str | None
    candidates: list[CandidateSummary] = Field(description="every candidate, best S first (unscored last)")
    select: str = Field("s", description="the run's winner rule: s, robust or pareto")
    pareto_front: list[str] = Field(default_factory=list, description="ids of the run's candidates no other "
                                    "dominates over (S, robustness, efficiency), by id (engine/selection.py)")


class DesignEntry(BaseModel):
    phase: Literal["thesis", "synthesis"]
    index: int
    params: list[float] | None
    valid: bool
    description: str
    attempts: int
    errors: list[str]
    source: str
    critique: str | None = Field(description="the control agent's critique of this design")
    picture_url: str | None


class RewardEntry(BaseModel):
    design_index: int
    index: int
    source_code: str | None
    valid: bool
    attempts: int
    first_attempt_ok: bool
    errors: list[str]
    model: str


class JudgeEntry(BaseModel):
    persona: str
    observation: str | None
    winner_id: str | None


class RoundTranscript(BaseModel):
    run_id: str
    round: int
    phase: RoundPhase
    started_at: datetime
    finished_at: datetime | None
    parameter_names: list[str]
    theses: list[DesignEntry]
    syntheses: list[DesignEntry]
    rewards: list[RewardEntry]
    candidates: list[CandidateSummary]
    winner_id: str | None
    best_s: float | None
    judges: list[JudgeEntry]


class DesignIssueOut(BaseModel):
    param: str
    value: float | str | None
    rule: str
    message: str


class DesignValidation(BaseModel):
    valid: bool
    issues: list[DesignIssueOut] = Field(description="the design space's verdict on the trained parameters")
    attempts: int = Field(description="design-agent attempts before this design was accepted")
    errors: list[str] = Field(description="the validator's complaints about the failed attempts")


class RewardValidation(BaseModel):
    stock: bool = Field(description="the task's stock reward (no check needed)")
    attempts: int
    first_attempt_ok: bool
    errors: list[str] = Field(description="the sandbox's reports on the failed attempts")
    check: dict[str, Any] | None = Field(description="the reward sandbox's report on the trained program")


class ValidationReport(BaseModel):
    design: DesignValidation
    reward: RewardValidation


class CurvePointOut(BaseModel):
    steps: int
    eval_reward: float
    s: float | None
    time_s: float


class ArtifactInfo(BaseModel):
    name: str
    kind: str
    size_bytes: int
    url: str


class CandidateDetail(CandidateSummary):
    task: str
    parameter_names: list[str]
    design: dict[str, float]
    xml: str
    physics: str = Field(description="the physics profile of its run: the one `xml` is built under")
    reward_code: str
    rationale: str
    critique: str
    validation: ValidationReport
    curve: list[CurvePointOut]
    artifacts: list[ArtifactInfo]
    video: VideoOut | None = Field(default=None, description="the rendered evaluation episode; None: not "
                                                             "attempted (not trained, or videos switched off)")
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class WorkerOut(BaseModel):
    id: str
    kind: str = Field(description="batched or local (a trainer process), custom, ray_cpu or ray_gpu")
    busy: bool
    run_id: str | None
    candidate_id: str | None = Field(description="the first of candidate_ids")
    since: datetime | None
    candidate_ids: list[str] = Field(default_factory=list, description="the batch it trains now")
    batch_width: int | None = Field(default=None, description="candidates per compiled program (current, else "
                                                              "last); None: one brax training per candidate")
    compiles: int | None = Field(default=None, description="XLA compilations of its program calls so far")
    cache_loads: int | None = Field(default=None, description="executables loaded from the persistent cache")
    batches: int | None = Field(default=None, description="program calls (batches) it completed")
    last_batch_train_time_s: float | None = Field(default=None, description="compile + run seconds of its last "
                                                                            "program call")
    restarts: int | None = Field(default=None, description="trainer processes restarted / actors replaced")
    details: dict[str, Any]


class ExecutorOut(BaseModel):
    id: str
    running: bool
    paused: bool
    active_runs: list[str]
    max_active_runs: int


class Workers(BaseModel):
    mode: str = Field(description="batched or local (trained by this process), custom or ray")
    workers: list[WorkerOut]
    executor: ExecutorOut


class EventOut(BaseModel):
    id: int
    kind: str
    data: dict[str, Any]
    created_at: datetime


class Events(BaseModel):
    run_id: str
    events: list[EventOut]
    next_after: int = Field(description="pass as `after` to get only newer events")


class Probe(BaseModel):
    """A bare probe's answer: its status word and nothing else (it answers without a token)."""

    status: Literal["alive", "ready", "unready"]


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: Literal["ok", "unreachable"]
    executor: Literal["running", "paused", "stopped"]
    version: str


class ParameterImportanceItem(BaseModel):
    name: str
    importance: float = Field(ge=0, le=1, description="share of the forest's impurity decrease; all sum to 1")


class ParameterImportance(BaseModel):
    """How much each design parameter explains S across the run's scored candidates."""

    run_id: str
    method: str = Field(description="the estimator")
    candidates: int = Field(description="scored candidates it was fitted on")
    parameters: list[ParameterImportanceItem] = Field(description="largest first; empty when it cannot be "
                                                                  "estimated (see reason)")
    reason: str | None = Field(default=None, description="why there is no estimate yet")


class RunExport(BaseModel):
    run: RunDetail
    columns: list[str] = Field(description="the candidate fields, design parameters and metrics, in CSV order")
    candidates: list[dict[str, Any]] = Field(description="one object per candidate, keyed by `columns`")
