"""Fixtures of the batched-trainer tests.

Compilation dominates on a CPU (about a minute for the batched PPO program and two for a SAC
program on two cores), so each program is compiled once per session: one batch of three ant
candidates (three designs, two reward programs, three seeds; PPO) and one of two hopper candidates
(two designs, two reward programs, two seeds; SAC), at tiny budgets; every other training reuses
those executables (same width, same reward table), which is itself one of the properties under
test. Test modules import nothing from tests/; helpers reach them as fixtures.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest
from suite_physics import TEST_PHYSICS

# Tiny PPO budget: 2,048 env steps (2 epochs x 2 training steps), 16 envs, 32-step episodes.
TINY = {"episode_length": 32, "eval_episodes": 16}
# Tiny SAC budget (the smoke profile's SAC sizes): 256 prefill steps, then 2 epochs of 24 actor steps of
# 16 envs (1,024 env steps), 2 gradient steps each; a 512-transition replay buffer, so the ring wraps.
SAC_TINY = {"episode_length": 32, "eval_episodes": 16, "max_replay_size": 512}


@pytest.fixture(scope="session")
def ant():
    from shared.tasks import get_task

    return get_task("ant")


@pytest.fixture(scope="session")
def task_rewards():
    """`task_rewards(task_name)` -> {"stock": source, "paper": source} (the shipped programs)."""
    from shared.tasks import get_task

    folder = resources.files("shared.rewards.programs")

    def sources(name: str) -> dict[str, str]:
        return {"stock": get_task(name).stock_reward_source(), "paper": folder.joinpath(f"{name}_paper.py").read_text()}

    return sources


@pytest.fixture(scope="session")
def reward_sources(task_rewards) -> dict[str, str]:
    return task_rewards("ant")


@pytest.fixture(scope="session")
def ant_designs(ant) -> list[list[float]]:
    """Three valid ant designs: the stock body, the published best, and a shorter-shinned stock body."""
    short = list(ant.design_space.default)
    short[5] = short[6] = 0.35
    designs = [list(ant.design_space.default), list(ant.published_best), short]
    assert all(not ant.design_space.validate(d) for d in designs)
    return designs


@pytest.fixture(scope="session")
def job_factory(task_rewards):
    """`job_factory(task, root, designs, seeds, rewards, prefix="c", overrides=TINY, physics="fast")` ->
    TrainingJobs, the i-th with designs[i], the reward named rewards[i] ("stock"/"paper") and seeds[i], in
    root/<prefix><i>."""
    from services.trainer_worker.hyperparams import Budget
    from services.trainer_worker.job import TrainingJob

    def make(task: str, root: Path, designs, seeds, rewards, prefix: str = "c", overrides: dict | None = None,
             physics: str = TEST_PHYSICS):
        sources = task_rewards(task)
        budget = Budget(profile="smoke", overrides=TINY if overrides is None else overrides)
        return [TrainingJob(candidate_id=f"{prefix}{i}", task=task, params=list(designs[i]),
                            reward_source=sources[rewards[i]], seed=seeds[i], budget=budget, physics=physics,
                            artifact_dir=str(Path(root) / f"{prefix}{i}"))
                for i in range(len(seeds))]

    return make


@pytest.fixture(scope="session")
def make_jobs(job_factory, ant_designs):
    """`make_jobs(root, designs=None, seeds=(0, 1, 2), rewards=("stock", "paper", "stock"))` -> ant TrainingJobs."""

    def make(root, designs=None, seeds=(0, 1, 2), rewards=("stock", "paper", "stock"), prefix="c"):
        return job_factory("ant", root, designs or ant_designs, seeds, rewards, prefix)

    return make


@pytest.fixture(scope="session")
def jax_cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("jax-cache")


@pytest.fixture(scope="session")
def counted_run(jax_cache_dir):
    """`counted_run(jobs, **run_batch_kwargs)` -> {"jobs", "run", "counter"}: run_batch under a CompileCounter."""
    from services.trainer_worker.batched.compile_count import CompileCounter
    from services.trainer_worker.batched.runner import run_batch

    def run(jobs, **kwargs):
        kwargs.setdefault("compilation_cache_dir", jax_cache_dir)
        with CompileCounter() as counter:
            result = run_batch(jobs, **kwargs)
        return {"jobs": jobs, "run": result, "counter": counter}

    return run


@pytest.fixture(scope="session")
def assert_same_training():
    """`assert_same_training(a, b, dir_a, dir_b)`: two CandidateResults (and their folders) of the same
    training, bit for bit: scores, every evaluation figure, step counts, the stored policy parameters."""
    from services.trainer_worker import artifacts

    def check(a, b, dir_a, dir_b) -> None:
        assert a.s == b.s and a.s_3d == b.s_3d
        assert a.evaluation == b.evaluation and a.steps == b.steps
        assert (Path(dir_a) / artifacts.POLICY).read_bytes() == (Path(dir_b) / artifacts.POLICY).read_bytes()

    return check


@pytest.fixture(scope="session")
def first_batch(tmp_path_factory, make_jobs, counted_run):
    """The ant batch: K = 3 candidates trained together, with its compile count."""
    root = tmp_path_factory.mktemp("batch3")
    return {**counted_run(make_jobs(root)), "root": root}


@pytest.fixture(scope="session")
def hopper():
    from shared.tasks import get_task

    return get_task("hopper")


@pytest.fixture(scope="session")
def make_hopper_jobs(job_factory, hopper):
    """`make_hopper_jobs(root, seeds=(0, 1), rewards=("stock", "paper"), prefix="h")` -> hopper TrainingJobs of
    the stock body (first) and the published best (second)."""
    designs = [list(hopper.design_space.default), list(hopper.published_best)]

    def make(root, seeds=(0, 1), rewards=("stock", "paper"), prefix="h", designs=designs):
        return job_factory("hopper", root, designs, seeds, rewards, prefix, overrides=SAC_TINY)

    return make


@pytest.fixture(scope="session")
def sac_run(counted_run):
    """counted_run for the SAC programs: evaluation runs one at a time (eval_batch=1), which with
    eval_episodes == num_envs (16) lets XLA share the physics between training and evaluation and
    saves a third of the compile time; the PPO tests keep the default (all runs in one vmap)."""

    def run(jobs, **kwargs):
        return counted_run(jobs, **{"eval_batch": 1, **kwargs})

    return run


@pytest.fixture(scope="session")
def hopper_batch(tmp_path_factory, make_hopper_jobs, sac_run):
    """The hopper batch: K = 2 SAC candidates trained together, with its compile count."""
    root = tmp_path_factory.mktemp("hopper2")
    return {**sac_run(make_hopper_jobs(root)), "root": root}
