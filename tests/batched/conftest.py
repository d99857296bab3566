"""Fixtures of the batched-trainer tests.

Compilation dominates on a CPU (about a minute for the batched PPO program on two cores), so the
file compiles it once: one session-scoped batch of three ant candidates (three designs, two reward
programs, three seeds) at a tiny budget; every other training in the file reuses that executable
(same width, same reward table), which is itself one of the properties under test. Test modules
import nothing from tests/; helpers reach them as fixtures.
"""

from __future__ import annotations

from importlib import resources

import pytest

# Tiny PPO budget: 2,048 env steps (2 epochs x 2 training steps), 16 envs, 32-step episodes.
TINY = {"episode_length": 32, "eval_episodes": 16}


@pytest.fixture(scope="session")
def ant():
    from shared.tasks import get_task

    return get_task("ant")


@pytest.fixture(scope="session")
def reward_sources(ant) -> dict[str, str]:
    folder = resources.files("shared.rewards.programs")
    return {"stock": ant.stock_reward_source(), "paper": folder.joinpath("ant_paper.py").read_text()}


@pytest.fixture(scope="session")
def ant_designs(ant) -> list[list[float]]:
    """Three valid ant designs: the stock body, the published best, and a shorter-shinned stock body."""
    short = list(ant.design_space.default)
    short[5] = short[6] = 0.35
    designs = [list(ant.design_space.default), list(ant.published_best), short]
    assert all(not ant.design_space.validate(d) for d in designs)
    return designs


@pytest.fixture(scope="session")
def make_jobs(ant_designs, reward_sources):
    """`make_jobs(root, designs=None, seeds=(0, 1, 2), rewards=("stock", "paper", "stock"))` -> TrainingJobs."""
    from services.trainer_worker.hyperparams import Budget
    from services.trainer_worker.job import TrainingJob

    def make(root, designs=None, seeds=(0, 1, 2), rewards=("stock", "paper", "stock"), prefix="c"):
        designs = designs or ant_designs
        return [TrainingJob(candidate_id=f"{prefix}{i}", task="ant", params=list(designs[i]),
                            reward_source=reward_sources[rewards[i]], seed=seeds[i],
                            budget=Budget(profile="smoke", overrides=TINY), artifact_dir=str(root / f"{prefix}{i}"))
                for i in range(len(seeds))]

    return make


@pytest.fixture(scope="session")
def jax_cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("jax-cache")


@pytest.fixture(scope="session")
def first_batch(tmp_path_factory, make_jobs, jax_cache_dir):
    """The file's one compiled batch: K = 3 candidates trained together, with its compile count."""
    from services.trainer_worker.batched.compile_count import CompileCounter
    from services.trainer_worker.batched.runner import run_batch

    root = tmp_path_factory.mktemp("batch3")
    jobs = make_jobs(root)
    with CompileCounter() as counter:
        run = run_batch(jobs, compilation_cache_dir=jax_cache_dir)
    return {"jobs": jobs, "run": run, "counter": counter, "root": root}
