"""Test doubles for the service: a trainer that scores by formula and leaves real files behind.

`FormulaTrainer` is a TrainerPort: S = 1000 * sum(params) + a reward-dependent term, like the engine
tests' FakeTrainer, but it also writes `curve.json` and `result.json` into the job's artifact folder
(so downloads, curves and the artifacts table have something real to serve), can wait on a gate
(to hold a run mid-round) and records every job it started and finished.
"""

from __future__ import annotations

import hashlib
import json
import threading
import time
from pathlib import Path

from services.orchestrator.engine.ports import TrainingOutcome


def formula_score(params, reward_source) -> float:
    bonus = int(hashlib.sha256((reward_source or "").encode()).hexdigest()[:4], 16) % 100
    return 1000.0 * sum(params) + bonus


def write_artifacts(artifact_dir: str, candidate_id: str, s: float) -> None:
    folder = Path(artifact_dir)
    folder.mkdir(parents=True, exist_ok=True)
    curve = [{"steps": 512 * i, "eval_reward": round(s / 1000 * i / 3, 4), "s": s * i / 3 if i else None,
              "time_s": 0.1 * i, "source": "d2c_evaluator"} for i in range(4)]
    for name, body in (("curve.json", curve), ("result.json", {"candidate_id": candidate_id, "s": s})):
        tmp = folder / f".{name}.tmp"
        tmp.write_text(json.dumps(body))
        tmp.replace(folder / name)


class FormulaTrainer:
    def __init__(self, delay_s: float = 0.0, gate: threading.Event | None = None, fail: set[str] | None = None):
        self.delay_s = delay_s
        self.gate = gate
        self.fail = fail or set()
        self.started: list[str] = []
        self.finished: list[str] = []
        self.jobs = []
        self._lock = threading.Lock()

    def train(self, jobs):
        for job in jobs:
            with self._lock:
                self.started.append(job.candidate_id)
                self.jobs.append(job)
            if self.gate is not None:
                assert self.gate.wait(30), "the test never opened the trainer's gate"
            if self.delay_s:
                time.sleep(self.delay_s)
            if job.candidate_id in self.fail:
                with self._lock:
                    self.finished.append(job.candidate_id)
                yield TrainingOutcome(candidate_id=job.candidate_id, ok=False, error="diverged")
                continue
            s = formula_score(job.params, job.reward_source)
            total = job.hyperparams().num_timesteps
            if job.stop_at_steps is not None and job.stop_at_steps < total:  # a halving rung: S so far
                with self._lock:
                    self.finished.append(job.candidate_id)
                yield TrainingOutcome(candidate_id=job.candidate_id, ok=True, s=s * job.stop_at_steps / total,
                                      env_steps=job.stop_at_steps, partial=True, artifact_dir=job.artifact_dir)
                continue
            write_artifacts(job.artifact_dir, job.candidate_id, s)
            with self._lock:
                self.finished.append(job.candidate_id)
            yield TrainingOutcome(candidate_id=job.candidate_id, ok=True, s=s, s_3d=1.1 * s,
                                  metrics={"forward_velocity": s / 1000, "episode_length": 64.0, "uprightness": 0.9,
                                           "control_energy": 3.0, "fall_rate": 0.0, "reward_forward": 1.5},
                                  artifact_dir=job.artifact_dir)
