"""The paper's hyperparameter table as data, the smoke profile, overrides and brax's step arithmetic."""

from __future__ import annotations

import pytest

from services.trainer_worker.hyperparams import (
    PAPER,
    SMOKE,
    Budget,
    HyperparamsError,
    PPOHyperparams,
    SACHyperparams,
    resolve,
)

# Appendix B, Table "RL training hyperparameters", column by column.
TABLE = {
    "ant": dict(algorithm="ppo", num_timesteps=8_000_000, episode_length=450, action_repeat=1, discounting=0.97,
                reward_scaling=25, learning_rate=3e-4, num_envs=256, batch_size=512, unroll_length=5,
                num_minibatches=8, num_updates_per_batch=4, entropy_cost=0.01),
    "half_cheetah": dict(algorithm="ppo", num_timesteps=5_000_000, episode_length=400, action_repeat=1,
                         discounting=0.95, reward_scaling=3, learning_rate=3e-4, num_envs=128, batch_size=512,
                         unroll_length=15, num_minibatches=16, num_updates_per_batch=8, entropy_cost=0.001),
    "hopper": dict(algorithm="sac", num_timesteps=400_000, episode_length=800, action_repeat=1, discounting=0.997,
                   reward_scaling=30, learning_rate=6e-4, num_envs=12, batch_size=48, normalize_observations=True,
                   min_replay_size=2048, max_replay_size=50_000, grad_updates_per_step=3, max_devices_per_host=1),
    "swimmer": dict(algorithm="ppo", num_timesteps=350_000, episode_length=600, action_repeat=1, discounting=0.97,
                    reward_scaling=5, learning_rate=3e-4, num_envs=128, batch_size=128, unroll_length=6,
                    num_minibatches=8, num_updates_per_batch=4, entropy_cost=0.001),
    "walker2d": dict(algorithm="sac", num_timesteps=500_000, episode_length=1000, action_repeat=1,
                     discounting=0.997, reward_scaling=5, learning_rate=6e-4, num_envs=12, batch_size=48,
                     normalize_observations=True, min_replay_size=4096, max_replay_size=65_536,
                     grad_updates_per_step=3, max_devices_per_host=1),
}


@pytest.mark.parametrize("task", sorted(TABLE))
def test_paper_profile_is_the_table(task):
    hp = PAPER[task]
    assert {k: getattr(hp, k) for k in TABLE[task]} == TABLE[task]
    assert hp.eval_episodes == 128
    if hp.algorithm == "ppo":  # "—" in the table: brax's defaults, what the published code passed
        assert hp.normalize_observations is False and hp.max_devices_per_host is None


@pytest.mark.parametrize("task, steps", [("ant", 8_028_160), ("half_cheetah", 5_160_960), ("hopper", 400_032),
                                         ("swimmer", 350_208), ("walker2d", 500_040)])
def test_paper_budgets_overshoot_little(task, steps):
    hp = PAPER[task]
    assert hp.expected_env_steps() == steps
    assert hp.num_timesteps <= steps <= 1.035 * hp.num_timesteps


def test_ppo_step_arithmetic_matches_brax():
    # brax: ceil(T / (evals_after_init * batch * unroll * minibatches)) epochs' worth, per eval.
    hp = PPOHyperparams(num_timesteps=1000, episode_length=10, discounting=0.9, reward_scaling=1, learning_rate=1e-3,
                        num_envs=4, batch_size=4, unroll_length=5, num_minibatches=2, num_updates_per_batch=1,
                        entropy_cost=0, num_evals=3)
    assert hp.env_steps_per_training_step == 40
    assert hp.expected_env_steps() == 2 * 13 * 40  # ceil(1000 / 80) = 13 training steps per epoch


def test_sac_step_arithmetic_counts_the_prefill():
    hp = SACHyperparams(num_timesteps=1000, episode_length=10, discounting=0.9, reward_scaling=1, learning_rate=1e-3,
                        num_envs=12, batch_size=8, min_replay_size=100, max_replay_size=500, grad_updates_per_step=2,
                        num_evals=2)
    assert hp.prefill_env_steps == 108  # ceil(100 / 12) actor steps of 12 envs
    assert hp.expected_env_steps() == 108 + 75 * 12  # ceil(892 / 12) = 75 actor steps


@pytest.mark.parametrize("task", sorted(TABLE))
def test_smoke_keeps_the_algorithm_and_learning_settings_and_is_tiny(task):
    paper, smoke = PAPER[task], SMOKE[task]
    assert smoke.algorithm == paper.algorithm
    for field in ("discounting", "reward_scaling", "learning_rate", "normalize_observations"):
        assert getattr(smoke, field) == getattr(paper, field)
    assert smoke.expected_env_steps() <= 2048 and smoke.num_envs <= 32 and smoke.episode_length <= 100
    assert smoke.eval_episodes == 32
    assert smoke.expected_env_steps() == smoke.num_timesteps  # the smoke sizes divide evenly: no overshoot


def test_resolve_profiles_and_overrides():
    assert resolve("hopper") == PAPER["hopper"]
    assert resolve("hopper", Budget(profile="smoke")) == SMOKE["hopper"]
    hp = resolve("ant", Budget(profile="smoke", overrides={"num_timesteps": 4096, "eval_episodes": 8}))
    assert (hp.num_timesteps, hp.eval_episodes, hp.num_envs) == (4096, 8, SMOKE["ant"].num_envs)


@pytest.mark.parametrize("overrides, fragment", [
    ({"num_envs": 24}, "batch_size * num_minibatches = 16 * 4 must be a multiple of num_envs = 24"),
    ({"learning_rate": -1.0}, "learning_rate: Input should be greater than 0"),
    ({"unroll_lenght": 4}, "unknown hyperparameter 'unroll_lenght' for PPO (ant); allowed: num_timesteps"),
    ({"min_replay_size": 10}, "unknown hyperparameter 'min_replay_size' for PPO"),
    ({"episode_length": 63, "action_repeat": 2}, "episode_length = 63 must be a multiple of action_repeat = 2"),
])
def test_bad_overrides_name_the_field_and_the_rule(overrides, fragment):
    with pytest.raises(HyperparamsError) as err:
        resolve("ant", Budget(profile="smoke", overrides=overrides))
    assert fragment in str(err.value)


def test_sac_replay_rules_and_algorithm_is_fixed():
    with pytest.raises(HyperparamsError, match="min_replay_size = 5000 must be below num_timesteps = 1024"):
        resolve("hopper", Budget(profile="smoke", overrides={"min_replay_size": 5000}))
    with pytest.raises(HyperparamsError, match="the paper fixes SAC for hopper"):
        resolve("hopper", Budget(overrides={"algorithm": "ppo"}))
    with pytest.raises(HyperparamsError, match="no hyperparameters for task 'crab'"):
        resolve("crab")


def test_the_paper_profile_is_read_from_each_task():
    from types import SimpleNamespace

    from services.trainer_worker.hyperparams import _paper_row
    from shared.tasks import all_tasks

    for task in all_tasks():  # the table lives on the Task: a sixth task brings its own row
        assert PAPER[task.name] == _paper_row(task)
        assert PAPER[task.name].algorithm == task.paper_training["algorithm"]
    with pytest.raises(ValueError, match=r"task 'crab': paper_training\['algorithm'\] = 'td3'; must be 'ppo' or 'sac'"):
        _paper_row(SimpleNamespace(name="crab", paper_training={"algorithm": "td3"}))
