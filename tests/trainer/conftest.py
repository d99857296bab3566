"""Fixtures of the trainer tests.

JAX compilation of brax's PPO/SAC dominates (about a minute each on a 2-core CPU), so the suite
trains as few times as possible: one smoke PPO run through the real CLI (a subprocess) and one smoke
SAC run in-process, each once per session; the pool tests train the PPO job again in Ray actors.
Every process shares the suite's persistent JAX compilation cache (tests/conftest.py), so an
identical program compiles once.

The tasks are parameters (D2C_TEST_PPO_TASK, D2C_TEST_SAC_TASK): any task whose paper algorithm
is PPO, resp. SAC.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from suite_physics import TEST_PHYSICS

REPO = Path(__file__).resolve().parents[2]
PPO_TASK = os.environ.get("D2C_TEST_PPO_TASK", "ant")
SAC_TASK = os.environ.get("D2C_TEST_SAC_TASK", "hopper")


@pytest.fixture(scope="session")
def jax_cache_dir() -> Path:
    return Path(os.environ["D2C_JAX_CACHE_DIR"])  # set by tests/conftest.py before anything compiles


@pytest.fixture(scope="session")
def ppo_task() -> str:
    return PPO_TASK


@pytest.fixture(scope="session")
def sac_task() -> str:
    return SAC_TASK


@pytest.fixture(scope="session")
def trainer_physics() -> str:
    """The physics profile of the trainer tests' jobs (TEST_PHYSICS)."""
    return TEST_PHYSICS


@pytest.fixture(scope="session")
def cli_ppo_run(tmp_path_factory):
    """`d2c train --task <ppo task> --budget smoke --seed 0 --json` in a subprocess: (process, stdout JSON, dir)."""
    out = tmp_path_factory.mktemp("cli-ppo") / "candidate"
    started = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "cli.main", "train", "--task", PPO_TASK, "--budget", "smoke",
                           "--seed", "0", "--physics", TEST_PHYSICS, "--out", str(out), "--json"],
                          capture_output=True, text=True, timeout=900, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {"proc": proc, "json": json.loads(proc.stdout), "dir": out, "seconds": time.perf_counter() - started}


@pytest.fixture(scope="session")
def sac_run(tmp_path_factory):
    """train_candidate on the SAC task, smoke budget, seed 0, in this process: (result, dir, progress events)."""
    from services.trainer_worker.hyperparams import Budget
    from services.trainer_worker.job import TrainingJob
    from services.trainer_worker.training import train_candidate
    from shared.tasks import get_task

    out = tmp_path_factory.mktemp("sac") / "candidate"
    task = get_task(SAC_TASK)
    job = TrainingJob(candidate_id=f"{SAC_TASK}-smoke", task=SAC_TASK, params=list(task.design_space.default),
                      budget=Budget(profile="smoke"), seed=0, physics=TEST_PHYSICS, artifact_dir=str(out))
    events = []
    result = train_candidate(job, progress=events.append)
    return {"job": job, "result": result, "dir": out, "events": events}


@pytest.fixture(scope="session")
def smoke_job():
    """`smoke_job(task, seed, artifact_dir, **fields)`: a TrainingJob of the task's default design, smoke budget."""
    from services.trainer_worker.hyperparams import Budget
    from services.trainer_worker.job import TrainingJob
    from shared.tasks import get_task

    def make(task: str, seed: int, artifact_dir, **fields) -> TrainingJob:
        defaults = {"candidate_id": f"{task}-seed{seed}", "params": list(get_task(task).design_space.default),
                    "budget": Budget(profile="smoke"), "physics": TEST_PHYSICS}
        return TrainingJob(task=task, seed=seed, artifact_dir=str(artifact_dir), **{**defaults, **fields})

    return make
