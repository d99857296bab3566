"""One candidate's environment inside the traced trainer: the task's CoDesignEnv with traced inputs.

`CoDesignEnv` holds three design- or reward-specific values: `sys` (the compiled model, which Brax's
`pipeline_init`/`pipeline_step` read), the design's initial pose and the reward function. Inside the
vmapped trainer each candidate gets `template.with_model(sys, init_q, reward_fn)`: a shallow copy of
the task's template environment whose three values are that candidate's traced slice, so physics,
observation, metrics and termination are exactly CoDesignEnv's, and nothing design- or
seed-specific is a compile-time constant. tests/batched/test_stacking.py pins the behaviour (the
view of each design steps exactly like that design's own CoDesignEnv).
"""

from __future__ import annotations

from functools import cache

import jax

from shared.envs.codesign_env import CoDesignEnv
from shared.physics import DEFAULT_PHYSICS
from shared.tasks import get_task


@cache
def template_env(task_name: str, physics: str = DEFAULT_PHYSICS) -> CoDesignEnv:
    """The task's default design with its stock reward under physics profile `physics`: the structure
    every batch of the task and profile shares."""
    task = get_task(task_name)
    return CoDesignEnv(task, task.design_space.to_xml(task.design_space.default, physics))


def candidate_env(template: CoDesignEnv, sys, init_q: jax.Array, reward_fn) -> CoDesignEnv:
    """`template` with another (typically traced) model, initial pose and reward function."""
    return template.with_model(sys, init_q, reward_fn)
