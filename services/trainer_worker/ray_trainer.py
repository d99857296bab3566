"""RayTrainer: Ray actors (one per GPU, else per CPU), each training a same-task batch with the batched program.

A submission's jobs are grouped by (task, resolved budget) and each group is cut into batches of
`width` candidates (settings.width, else ceil(group size / actors): a 16-candidate round on N actors
becomes N batches). Every batch of a group is one program call of that width on one actor (a short
batch is padded), so each actor compiles once per round and keeps the executable for later rounds
with the same reward programs (BO, RoboMoRe, the stock reward, the final retraining over seeds). Pin
`width` to keep that executable when rounds shrink (rejections, retries): with 8 GPUs and 16-candidate
rounds, width=2.

Everything else is RayTrainerPool's (services.trainer_worker.pool): the cluster address (explicit,
D2C_RAY_ADDRESS, RAY_ADDRESS, else a private local runtime with an allowlisted environment), the
cluster-token check, replacements that wait in a "starting" set until placed, start_timeout_s,
the per-batch wall-clock limit (the largest of its candidates') with actor replacement, and
re-dispatch of a lost actor's *unfinished* candidates, attempts counted per candidate.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator

from services.trainer_worker.job import TrainingJob
from services.trainer_worker.pool import DispatchInfo, RayTrainerPool
from services.trainer_worker.pool_result import PoolResult
from services.trainer_worker.progress import ProgressFn
from services.trainer_worker.trainers import (
    CheckedSubmit,
    OnStart,
    TrainerSettings,
    WorkerStats,
    WorkerStatus,
    plan_batches,
)


class RayTrainer(CheckedSubmit):
    def __init__(self, settings: TrainerSettings | None = None):
        settings = settings if settings is not None else TrainerSettings(kind="ray")
        if settings.kind != "ray":
            raise ValueError(f"RayTrainer takes settings of kind 'ray', got kind={settings.kind!r} (build_trainer "
                             "picks the class from settings.kind)")
        self.settings = settings
        s = settings
        self._turn = threading.Lock()
        self._on_start: OnStart | None = None
        self._progress: ProgressFn | None = None
        self.pool = RayTrainerPool(s.workers, use_gpus=s.use_gpus, gpus_per_actor=s.gpus_per_actor,
                                   cpus_per_actor=s.cpus_per_actor, timeout_s=s.time_limit_s,
                                   max_attempts=s.max_attempts, retry_timeouts=s.retry_timeouts,
                                   compilation_cache_dir=s.cache_dir(), memory_fraction=s.memory_fraction,
                                   start_timeout_s=s.start_timeout_s, address=s.ray_address,
                                   on_dispatch=self._dispatched, pass_env=s.pass_env, local_num_cpus=s.ray_num_cpus,
                                   local_num_gpus=s.ray_num_gpus)
        kind = "ray_gpu" if self.pool.use_gpus else "ray_cpu"
        self._stats = [WorkerStats(f"ray-{i}", kind) for i in range(self.pool.num_actors)]

    @property
    def num_actors(self) -> int:
        return self.pool.num_actors

    def describe(self) -> list[dict]:
        """Each actor's pid and what it sees (names only); waits until every actor is up."""
        with self._turn:
            return self.pool.describe()

    # ---- callbacks from the pool (the submitting thread) ----------------------------------------------------
    def _dispatched(self, info: DispatchInfo) -> None:
        self._stats[info.slot].adding(info.candidate_id)
        if self._on_start is not None:
            self._on_start(info.candidate_id, f"ray-{info.slot}")

    def _message(self, slot: int, message) -> None:
        if message.type == "progress":
            if self._progress is not None:
                self._progress(message.event)
        elif message.type == "call":
            self._stats[slot].program_call(message)
        elif message.type == "batch":
            self._stats[slot].update(batch_width=message.width)

    # ---- the interface (submit: CheckedSubmit) ---------------------------------------------------------------
    def _submit(self, jobs: list[TrainingJob], on_start: OnStart | None,
                progress: ProgressFn | None) -> Iterator[PoolResult]:
        with self._turn:
            self._on_start, self._progress = on_start, progress
            try:
                batches = plan_batches(jobs, self.pool.num_actors, self.settings.width)
                for result in self.pool.submit_batches(batches, eval_batch=self.settings.eval_batch,
                                                       on_message=self._message):
                    if result.worker is not None and result.worker.startswith("ray-"):
                        self._stats[int(result.worker[4:])].finished(result.candidate_id)
                    yield result
            finally:
                self._on_start = self._progress = None
                for stats in self._stats:
                    stats.idle()

    def status(self) -> list[WorkerStatus]:
        out = []
        for slot in self.pool.slots:
            described = slot.described or {}
            out.append(self._stats[slot.index].snapshot().model_copy(
                update={"pid": slot.pid, "gpu_ids": list(described.get("gpu_ids", [])), "restarts": slot.generation}))
        return out

    def close(self) -> None:
        self.pool.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
