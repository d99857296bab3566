"""What the per-task test modules share: random rollouts of the stock env, metric checks, per-task test ids."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import cache, cached_property
from typing import Any

import jax
import jax.numpy as jp
import numpy as np
import pytest

from shared.tasks import get_task
from shared.tasks.base import Task

N_ENVS = 2
N_STEPS = 12


def one(tree, *index: int):
    """The leaves of a batched pytree at `index` (env, or env and step)."""
    return jax.tree_util.tree_map(lambda x: x[index], tree)


@dataclass(frozen=True)
class Rollout:
    """N_ENVS stock envs reset and stepped N_STEPS times with random actions in [-1, 1]."""

    env: Any
    states: tuple[Any, ...]  # states[0] is the reset; states[t] follows actions[t - 1]; leaves (envs, ...)
    actions: jax.Array  # (steps, envs, action_size)

    def transition(self, t: int, i: int) -> tuple[Any, Any, jax.Array]:
        """Env i's pipeline states before and after step t, and the action that took it there."""
        return one(self.states[t - 1].pipeline_state, i), one(self.states[t].pipeline_state, i), self.actions[t - 1][i]

    def metrics(self, task: Task, t: int, i: int) -> dict[str, jax.Array]:
        prev, cur, action = self.transition(t, i)
        return task.metrics(prev, cur, action, self.env.dt)

    @cached_property
    def trajectory(self):
        """The stepped states (the reset left out) stacked along time: leaves (envs, steps, ...)."""
        return jax.tree_util.tree_map(lambda *x: jp.stack(x, axis=1), *self.states[1:])


def _stepped(stock_env, task_name: str, reset_keys: jax.Array, actions: jax.Array) -> Rollout:
    env, reset, step = stock_env(task_name)
    states = [reset(reset_keys)]
    for action in actions:
        states.append(step(states[-1], action))
    return Rollout(env, tuple(states), actions)


@cache
def rollout_with_step_keys(stock_env, task_name: str) -> Rollout:
    """Reset from PRNGKey(1); step t's actions for every env drawn from the t-th split of PRNGKey(2)."""
    size = get_task(task_name).action_size
    actions = jp.stack([jax.random.uniform(key, (N_ENVS, size), minval=-1.0, maxval=1.0)
                        for key in jax.random.split(jax.random.PRNGKey(2), N_STEPS)])
    return _stepped(stock_env, task_name, jax.random.split(jax.random.PRNGKey(1), N_ENVS), actions)


@cache
def rollout_with_env_keys(stock_env, task_name: str) -> Rollout:
    """Reset env i from the i-th split of PRNGKey(0); all of env i's actions drawn from that key folded with 1."""
    size = get_task(task_name).action_size
    keys = jax.random.split(jax.random.PRNGKey(0), N_ENVS)
    per_env = jp.stack([jax.random.uniform(jax.random.fold_in(key, 1), (N_STEPS, size), minval=-1.0, maxval=1.0)
                        for key in keys])
    return _stepped(stock_env, task_name, keys, jp.swapaxes(per_env, 0, 1))


def assert_documented_metrics(task: Task, metrics: dict[str, jax.Array]) -> None:
    """The metrics dict holds exactly the documented keys, in order, each finite with its documented shape."""
    assert tuple(metrics) == tuple(task.metrics_keys)
    for spec in task.metric_specs:
        value = np.asarray(metrics[spec.name])
        assert value.shape == spec.shape, spec.name
        assert np.all(np.isfinite(value)), spec.name


def each_task(specs: Sequence[Any]) -> list[Any]:
    """One pytest param per task spec, its id the task's name."""
    return [pytest.param(spec, id=spec.task.name) for spec in specs]


def each_case(specs: Sequence[Any], cases: Callable[[Any], Iterable[tuple[str | None, Any]]]) -> list[Any]:
    """One pytest param (spec, case) per case of each task, its id "task-case" (the task's name for a None label)."""
    return [pytest.param(spec, case, id=spec.task.name if label is None else f"{spec.task.name}-{label}")
            for spec in specs for label, case in cases(spec)]
