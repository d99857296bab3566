"""RL hyperparameters per task as data: the paper's table (Appendix B), the smoke profile, overrides.

`PAPER` is Table "RL training hyperparameters" of the paper, value for value. Entries the table
leaves blank ("—") take brax's own default, which is what the published code passed (nothing):
PPO tasks do not normalise observations, PPO spreads over every local device. Three fields are
ours, not the paper's, and say so: `num_evals` (training-curve points, brax's `num_evals`),
`eval_episodes` (the evaluation protocol's N, docs/evaluation.md) and nothing else.

`SMOKE` keeps each task's algorithm and its discounting, reward scaling, learning rate, entropy
cost and normalisation, and shrinks every size so one candidate trains in seconds on a CPU (JAX
compilation, not training, then dominates: DESIGN.md §6).

`Budget` names a profile plus explicit overrides of any field; `resolve` turns (task, budget) into
validated hyperparameters, naming the field and the rule when a value is refused.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from shared.tasks import all_tasks

Algorithm = Literal["ppo", "sac"]
Profile = Literal["paper", "smoke"]

PositiveInt = Annotated[int, Field(gt=0)]


class _Common(BaseModel):
    """Fields both algorithms take (names as brax's `train` spells them)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    num_timesteps: PositiveInt
    episode_length: PositiveInt
    action_repeat: PositiveInt = 1
    discounting: Annotated[float, Field(gt=0.0, le=1.0)]
    reward_scaling: Annotated[float, Field(gt=0.0)]
    learning_rate: Annotated[float, Field(gt=0.0)]
    num_envs: PositiveInt
    batch_size: PositiveInt
    normalize_observations: bool = False
    max_devices_per_host: PositiveInt | None = None
    # Ours, not the paper's table.
    num_evals: Annotated[int, Field(ge=2)] = 10
    eval_episodes: PositiveInt = 128

    @model_validator(mode="after")
    def _episode_fits_action_repeat(self):
        if self.episode_length % self.action_repeat:
            raise ValueError(f"episode_length = {self.episode_length} must be a multiple of action_repeat = "
                             f"{self.action_repeat} (an episode is a whole number of policy steps)")
        return self

    @property
    def policy_steps_per_episode(self) -> int:
        return self.episode_length // self.action_repeat


class PPOHyperparams(_Common):
    algorithm: Literal["ppo"] = "ppo"
    unroll_length: PositiveInt
    num_minibatches: PositiveInt
    num_updates_per_batch: PositiveInt
    entropy_cost: Annotated[float, Field(ge=0.0)]

    @model_validator(mode="after")
    def _batches_divide(self):
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError(f"batch_size * num_minibatches = {self.batch_size} * {self.num_minibatches} must be a "
                             f"multiple of num_envs = {self.num_envs} (brax PPO collects whole env batches)")
        return self

    @property
    def env_steps_per_training_step(self) -> int:
        return self.batch_size * self.unroll_length * self.num_minibatches * self.action_repeat

    def expected_env_steps(self) -> int:
        """Environment steps brax's `ppo.train` will take: whole epochs, so at least num_timesteps."""
        evals_after_init = max(self.num_evals - 1, 1)
        per_epoch = math.ceil(self.num_timesteps / (evals_after_init * self.env_steps_per_training_step))
        return evals_after_init * per_epoch * self.env_steps_per_training_step


class SACHyperparams(_Common):
    algorithm: Literal["sac"] = "sac"
    min_replay_size: Annotated[int, Field(ge=0)]
    max_replay_size: PositiveInt
    grad_updates_per_step: PositiveInt

    @model_validator(mode="after")
    def _replay_sizes(self):
        if self.min_replay_size >= self.num_timesteps:
            raise ValueError(f"min_replay_size = {self.min_replay_size} must be below num_timesteps = "
                             f"{self.num_timesteps}, or no gradient step would ever run")
        if self.max_replay_size < max(self.min_replay_size, self.batch_size * self.grad_updates_per_step):
            raise ValueError(f"max_replay_size = {self.max_replay_size} must hold min_replay_size = "
                             f"{self.min_replay_size} and one sample of batch_size * grad_updates_per_step = "
                             f"{self.batch_size * self.grad_updates_per_step}")
        return self

    @property
    def prefill_env_steps(self) -> int:
        return math.ceil(self.min_replay_size / self.num_envs) * self.num_envs * self.action_repeat

    def expected_env_steps(self) -> int:
        """Environment steps brax's `sac.train` will take: the replay prefill plus whole epochs."""
        evals_after_init = max(self.num_evals - 1, 1)
        per_actor_step = self.num_envs * self.action_repeat
        per_epoch = -(-(self.num_timesteps - self.prefill_env_steps) // (evals_after_init * per_actor_step))
        return self.prefill_env_steps + evals_after_init * per_epoch * per_actor_step


Hyperparams = PPOHyperparams | SACHyperparams


def _ppo(**kw) -> PPOHyperparams:
    return PPOHyperparams(**kw)


def _sac(**kw) -> SACHyperparams:
    return SACHyperparams(**kw)


def _paper_row(task) -> Hyperparams:
    """The Task's row of the paper's Table "RL training hyperparameters" (Appendix B), validated."""
    row = dict(task.paper_training)
    algorithm = row.pop("algorithm", None)
    if algorithm not in ("ppo", "sac"):
        raise ValueError(f"task {task.name!r}: paper_training['algorithm'] = {algorithm!r}; must be 'ppo' or 'sac'")
    return (_ppo if algorithm == "ppo" else _sac)(**row)


# Each Task holds its row (shared/tasks/<name>.py, `paper_training`). `num_evals` (ours) is chosen per
# task so that brax's whole-epoch arithmetic overshoots num_timesteps least while still drawing a curve:
# ant 8,028,160 steps (+0.35 %), half_cheetah 5,160,960 (+3.2 %), hopper 400,032, swimmer 350,208,
# walker2d 500,040 (see expected_env_steps and docs/training.md).
PAPER: dict[str, Hyperparams] = {task.name: _paper_row(task) for task in all_tasks()}

# Sizes of the smoke profile: one candidate in seconds of training on a CPU.
SMOKE_SIZES: dict[Algorithm, dict[str, Any]] = {
    "ppo": dict(num_timesteps=2048, episode_length=64, num_envs=16, batch_size=16, unroll_length=8,
                num_minibatches=4, num_updates_per_batch=2, num_evals=3, eval_episodes=32),
    "sac": dict(num_timesteps=1024, episode_length=64, num_envs=16, batch_size=32, min_replay_size=256,
                max_replay_size=4096, grad_updates_per_step=2, num_evals=3, eval_episodes=32),
}

SMOKE: dict[str, Hyperparams] = {
    name: type(hp).model_validate({**hp.model_dump(), **SMOKE_SIZES[hp.algorithm]}) for name, hp in PAPER.items()
}

PROFILES: dict[str, dict[str, Hyperparams]] = {"paper": PAPER, "smoke": SMOKE}


class Budget(BaseModel):
    """A profile (`paper`: the table; `smoke`: tiny) plus explicit overrides of any field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    profile: Profile = "paper"
    overrides: dict[str, int | float | bool | str | None] = Field(default_factory=dict)


class HyperparamsError(ValueError):
    """A budget that does not resolve to valid hyperparameters; the message names field and rule."""


def fields_of(algorithm: Algorithm) -> tuple[str, ...]:
    model = PPOHyperparams if algorithm == "ppo" else SACHyperparams
    return tuple(model.model_fields)


def resolve(task: str, budget: Budget | None = None) -> Hyperparams:
    """The hyperparameters `budget` gives `task`, validated."""
    budget = budget or Budget()
    table = PROFILES[budget.profile]
    if task not in table:
        raise HyperparamsError(f"no hyperparameters for task {task!r}; tasks with a table row: "
                               f"{', '.join(sorted(table))}")
    base = table[task]
    if not budget.overrides:
        return base
    allowed = fields_of(base.algorithm)
    unknown = sorted(set(budget.overrides) - set(allowed))
    if unknown:
        raise HyperparamsError(f"unknown hyperparameter {unknown[0]!r} for {base.algorithm.upper()} ({task}); "
                               f"allowed: {', '.join(f for f in allowed if f != 'algorithm')}")
    if budget.overrides.get("algorithm", base.algorithm) != base.algorithm:
        raise HyperparamsError(f"algorithm = {budget.overrides['algorithm']!r} cannot be overridden: the paper "
                               f"fixes {base.algorithm.upper()} for {task}")
    try:
        return type(base).model_validate({**base.model_dump(), **budget.overrides})
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "hyperparameters"
        raise HyperparamsError(f"{task} {budget.profile} budget with overrides {budget.overrides}: "
                               f"{where}: {first['msg']}") from None
