"""A trainer for `d2c serve` subprocesses in tests (D2C_TRAINER_FACTORY=scripted_trainer:make_trainer).

Each job takes D2C_TEST_TRAIN_DELAY_S seconds (default 2), then writes result.json atomically; every
start and every completion is appended to D2C_TEST_TRAIN_LOG ("start <id> <pid>" / "done <id> <pid>"),
so a test can count trainings across a SIGKILL and a restart.
"""

from __future__ import annotations

import os
import time

from service_fakes import formula_score, write_artifacts

from services.orchestrator.engine.ports import TrainingOutcome


class ScriptedTrainer:
    def __init__(self, delay_s: float, log_path: str | None):
        self.delay_s = delay_s
        self.log_path = log_path

    def _log(self, line: str) -> None:
        if self.log_path:
            with open(self.log_path, "a") as f:
                f.write(f"{line} {os.getpid()}\n")
                f.flush()
                os.fsync(f.fileno())

    def train(self, jobs):
        for job in jobs:
            self._log(f"start {job.candidate_id}")
            time.sleep(self.delay_s)
            s = formula_score(job.params, job.reward_source)
            write_artifacts(job.artifact_dir, job.candidate_id, s)
            self._log(f"done {job.candidate_id}")
            yield TrainingOutcome(candidate_id=job.candidate_id, ok=True, s=s, s_3d=1.1 * s,
                                  metrics={"forward_velocity": s / 1000, "episode_length": 64.0},
                                  artifact_dir=job.artifact_dir)


def make_trainer(settings) -> ScriptedTrainer:
    return ScriptedTrainer(float(os.environ.get("D2C_TEST_TRAIN_DELAY_S", "2")), os.environ.get("D2C_TEST_TRAIN_LOG"))
