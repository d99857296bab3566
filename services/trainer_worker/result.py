"""What a trained candidate produced: the models written to result.json and curve.json."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

RESULT_SCHEMA_VERSION = 1


class EvaluationSummary(BaseModel):
    """N evaluation episodes of one policy mode; every mean is over episodes (docs/evaluation.md)."""

    model_config = ConfigDict(extra="forbid")

    deterministic: bool
    episodes: int
    max_steps: int
    s: float
    s_std: float
    s_3d: float
    s_3d_std: float
    episode_return: float
    episode_return_std: float
    episode_length: float
    fall_rate: float
    forward_velocity: float
    control_energy: float
    displacement: float
    forward_displacement: float
    energy_per_metre: float | None
    uprightness: float
    reward_components: dict[str, float]
    nonfinite_reward_steps: float


class CurvePoint(BaseModel):
    model_config = ConfigDict(extra="forbid")

    steps: int
    eval_reward: float
    s: float | None
    time_s: float
    source: Literal["d2c_evaluator", "brax_evaluator"]


class StepCounts(BaseModel):
    model_config = ConfigDict(extra="forbid")

    requested: int
    actual: int
    expected: int = Field(description="what brax's epoch arithmetic predicts (hyperparams.expected_env_steps)")


class TimingInfo(BaseModel):
    model_config = ConfigDict(extra="forbid")

    wall_time_s: float
    train_time_s: float
    eval_time_s: float
    steps_per_second: float = Field(description="actual training env steps / train_time_s (compile included)")
    brax_steps_per_second: float | None = Field(
        default=None, description="brax's own training/sps of the last epoch (compile excluded)")
    # Batched training (services/trainer_worker/batched): one program trains several candidates, so the
    # per-candidate figures above count the whole shared program time; these say what the batch cost.
    # Null for train_candidate, where brax compiles inside its own train().
    compile_s: float | None = Field(
        default=None, description="seconds this program call spent lowering and compiling (0: the program was "
                                  "cached), shared by the batch")
    batch_width: int | None = Field(default=None, description="candidates the program trained at once, padding "
                                                              "included")
    batch_candidates: int | None = Field(default=None, description="real candidates of the program call")
    batch_wall_time_s: float | None = Field(
        default=None, description="seconds from train_batch's start until this program call returned (checks, "
                                  "stacking, compilation, training and evaluation), shared by the batch")
    batch_steps_per_second: float | None = Field(
        default=None, description="training env steps of all real candidates of the call / (compile_s + the "
                                  "program's run seconds): the batch's throughput")
    # XLA work of the program call that trained this candidate (batched: the one jitted program, shared by
    # the batch; train_candidate: every function brax jits), counted with batched.compile_count.CompileCounter.
    # Lets a caller count compiles per worker per round; null in results written before the fields existed.
    compiles: int | None = Field(
        default=None, ge=0, description="executables XLA compiled for this candidate's program call (0: reused from "
                                        "the process or loaded from the persistent cache)")
    cache_loads: int | None = Field(
        default=None, ge=0, description="executables loaded from the persistent compilation cache instead of "
                                        "compiled, in the same call")
    call_id: str | None = Field(
        default=None, description="the program call (batched) or train_candidate call that trained this candidate; "
                                  "candidates trained together share it, so compiles are counted once per call")


class PolicyInfo(BaseModel):
    """Enough to rebuild the inference function from policy.msgpack (policy_io.load_policy)."""

    model_config = ConfigDict(extra="forbid")

    file: str
    format: Literal["flax-msgpack"] = "flax-msgpack"
    algorithm: Literal["ppo", "sac"]
    observation_size: int
    action_size: int
    normalize_observations: bool
    network: dict[str, list[int]]


class RobustnessSummary(BaseModel):
    """The candidate's policy on M perturbed models (shared/robustness.py, docs/evaluation.md "Robustness")."""

    model_config = ConfigDict(extra="forbid")

    profile: str = Field(description="the perturbation profile as name@version")
    models: int
    episodes: int = Field(description="evaluation episodes per perturbed model (the protocol's N)")
    s_nominal: float = Field(description="the headline S (stochastic policy, the unperturbed model)")
    s_perturbed: list[float] = Field(description="S under each perturbed model, in the profile's order")
    fall_rate_perturbed: list[float]
    s_mean: float
    s_p10: float = Field(description="10th percentile of s_perturbed (linear interpolation)")
    robustness: float | None = Field(description="s_p10 / s_nominal; null when s_nominal <= 0")
    perturbations: list[dict[str, float]] = Field(description="each model's friction factor, mean mass and gear "
                                                              "factors and observation noise")
    eval_time_s: float = Field(description="seconds the robustness evaluation took (compilation included)")
    compile_s: float = Field(0.0, description="of which lowering and compiling its program (0: cached)")


class CandidateResult(BaseModel):
    """result.json: written last, so its presence marks the candidate complete."""

    model_config = ConfigDict(extra="forbid")

    schema_version: int = RESULT_SCHEMA_VERSION
    candidate_id: str
    task: str
    fingerprint: str
    seed: int
    params: list[float] | None
    xml_sha256: str
    reward_sha256: str
    reward_is_stock: bool
    reward_loaded_as: Literal["shipped", "checked"]
    algorithm: Literal["ppo", "sac"]
    budget_profile: str
    # The physics profile the design was built under (shared.physics); older results predate it.
    physics: str = "reference"
    overrides: dict[str, int | float | bool | str | None]
    hyperparameters: dict[str, int | float | bool | str | None]
    steps: StepCounts
    # Headline score: the stochastic policy, as the published code evaluated (docs/evaluation.md).
    s: float
    s_std: float
    s_3d: float
    s_3d_std: float
    evaluation: dict[Literal["stochastic", "deterministic"], EvaluationSummary]
    timing: TimingInfo
    # Null when the robustness evaluation was off (the job's profile "off") or the result predates it.
    robustness: RobustnessSummary | None = None
    policy: PolicyInfo
    artifacts: dict[str, str]
    versions: dict[str, str]
    device: dict[str, str | int]
    created_at: str
