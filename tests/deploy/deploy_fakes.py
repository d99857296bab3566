"""RayTrainerPool with a trivial train function, for cluster tests where JAX compilation would dominate.

The pool itself is unchanged: only its actor class is swapped for a TrainerActor whose `train` runs
the pool's own `run_job` with `marker_train` instead of `train_candidate`. The train function records
where it ran (Ray node id, pid, attempt) in the candidate's folder, so a test can tell which node
finished which candidate and that nothing ran twice to completion. The module is pickled by value,
so cluster nodes need not import it from the tests folder.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import ray
import ray.cloudpickle

from services.trainer_worker.job import TrainingJob
from services.trainer_worker.pool import RayTrainerPool, TrainerActor, run_job

ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])

TRAIN_SECONDS = 5.0


def marker_train(job: TrainingJob) -> None:
    """Write started-<pid>.json, sleep TRAIN_SECONDS, write done.json (atomically). Returns no CandidateResult."""
    folder = Path(job.artifact_dir)
    folder.mkdir(parents=True, exist_ok=True)
    where = {"candidate_id": job.candidate_id, "node_id": ray.get_runtime_context().get_node_id(),
             "pid": os.getpid(), "gpu_ids": [str(g) for g in ray.get_gpu_ids()]}
    (folder / f"started-{os.getpid()}.json").write_text(json.dumps(where))
    time.sleep(TRAIN_SECONDS)
    tmp = folder / f".done-{os.getpid()}.tmp"
    tmp.write_text(json.dumps({**where, "finished_at": time.time()}))
    os.replace(tmp, folder / "done.json")


class MarkerTrainerActor(TrainerActor):
    def where(self) -> dict:
        return {"node_id": ray.get_runtime_context().get_node_id(), "pid": os.getpid(),
                "gpu_ids": [str(g) for g in ray.get_gpu_ids()]}

    def train(self, job_json: str) -> str:
        return run_job(TrainingJob.model_validate_json(job_json), marker_train).model_dump_json()


class MarkerTrainerPool(RayTrainerPool):
    """RayTrainerPool, every actor (first ones and replacements) a MarkerTrainerActor."""

    def _start_slot(self, index: int, generation: int = 0):
        self._actor_class = ray.remote(MarkerTrainerActor)
        return super()._start_slot(index, generation)

    def where(self) -> list[dict]:
        return ray.get([slot.actor.where.remote() for slot in self._slots])


def started_markers(artifact_dir: str | Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(Path(artifact_dir).glob("started-*.json"))]


def done_marker(artifact_dir: str | Path) -> dict | None:
    path = Path(artifact_dir) / "done.json"
    return json.loads(path.read_text()) if path.exists() else None
