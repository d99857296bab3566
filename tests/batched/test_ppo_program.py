"""The batched PPO program against brax's ppo.train: epoch arithmetic, seed-derived keys and networks."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from services.trainer_worker import brax_compat
from services.trainer_worker.batched.candidate_env import template_env
from services.trainer_worker.batched.ppo import PPOProgram
from services.trainer_worker.batched.reward_dispatch import RewardTable, slot_of
from services.trainer_worker.hyperparams import PAPER, SMOKE, Budget, resolve
from shared.rewards.compile import compile_reward
from shared.tasks import get_task

PPO_TASKS = sorted(name for name, hp in PAPER.items() if hp.algorithm == "ppo")


def _program(task_name: str, hp) -> PPOProgram:
    task = get_task(task_name)
    source = task.stock_reward_source()
    return PPOProgram(template_env(task_name), hp, RewardTable(task, [slot_of(source, compile_reward(source))]))


@pytest.mark.parametrize("task_name", PPO_TASKS)
@pytest.mark.parametrize("profile", ["paper", "smoke"])
def test_env_steps_follow_brax_epoch_arithmetic(task_name, profile):
    hp = (PAPER if profile == "paper" else SMOKE)[task_name]
    program = _program(task_name, hp)
    assert program.total_env_steps == hp.expected_env_steps()
    steps = program.curve_steps()
    assert len(steps) == hp.num_evals and steps[0] == 0 and steps[-1] == hp.expected_env_steps()


@pytest.mark.slow
def test_keys_and_initial_networks_are_brax_ppo_trains(ant):
    """Same seed -> the same initial policy and value parameters as brax's ppo.train (its
    num_timesteps=0 path returns them), i.e. the same key derivation and the same networks."""
    from brax.training.agents.ppo import train as ppo

    from shared.envs import CoDesignEnv

    brax_compat.install()
    hp = resolve("ant", Budget(profile="smoke", overrides={"episode_length": 32}))
    program = _program("ant", hp)
    env = CoDesignEnv(ant, ant.design_space.to_xml(ant.design_space.default))
    seed = 7
    _, (normalizer, policy, value), _ = ppo.train(
        environment=brax_compat.keep_metric_keys(env), num_timesteps=0, num_envs=hp.num_envs,
        episode_length=hp.episode_length, batch_size=hp.batch_size, num_minibatches=hp.num_minibatches,
        unroll_length=hp.unroll_length, seed=seed)

    def ours(seed):
        return program.initial_params(program.network((ant.obs_size,), ant.action_size), program.keys(seed))

    mine = ours(jax.numpy.int32(seed))  # eagerly: a few small ops, no compilation worth having
    for got, want in zip(jax.tree_util.tree_leaves((mine.policy, mine.value)),
                         jax.tree_util.tree_leaves((policy, value)), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    other = ours(jax.numpy.int32(seed + 1))
    assert not all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(
        jax.tree_util.tree_leaves(other.policy), jax.tree_util.tree_leaves(mine.policy), strict=True))
