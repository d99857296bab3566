"""The trainers a service owns, shared by all its runs, and what `GET /api/workers` reports of them.

- `InProcessTrainer`: a TrainerPort in this process (LocalTrainer for `--workers 0`, or an injected
  one), one candidate at a time for the whole service: runs take turns candidate by candidate.
- `RayPoolTrainer`: services.trainer_worker's RayTrainerPool with N actors (CPU, or one GPU each);
  one run's wave at a time, jobs dispatched as actors free up.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime

from services.orchestrator.adapters import LocalTrainer, outcome_from_result
from services.orchestrator.engine.ports import TrainerPort, TrainingOutcome
from services.orchestrator.storage.tables import utcnow
from services.trainer_worker.job import TrainingJob

OnStart = Callable[[str, str], None]  # (candidate id, worker id), called when a trainer takes the job


@dataclass
class WorkerStatus:
    id: str
    kind: str
    busy: bool = False
    run_id: str | None = None
    candidate_id: str | None = None
    since: datetime | None = None
    details: dict = field(default_factory=dict)


class InProcessTrainer:
    def __init__(self, trainer: TrainerPort | None = None, mode: str = "in_process"):
        self.mode = mode
        self._trainer = trainer if trainer is not None else LocalTrainer()
        self._lock = threading.Lock()
        self._status = WorkerStatus(id="local-0", kind=mode)

    def train(self, run_id: str, jobs: Sequence[TrainingJob], on_start: OnStart) -> Iterator[TrainingOutcome]:
        for job in jobs:
            with self._lock:
                self._status.busy, self._status.run_id = True, run_id
                self._status.candidate_id, self._status.since = job.candidate_id, utcnow()
                try:
                    on_start(job.candidate_id, self._status.id)
                    outcomes = list(self._trainer.train([job]))
                finally:
                    self._status.busy, self._status.run_id, self._status.candidate_id = False, None, None
                    self._status.since = None
            yield from outcomes  # outside the lock: the caller stores it while another run may train

    def workers(self) -> list[WorkerStatus]:
        s = self._status
        return [WorkerStatus(id=s.id, kind=s.kind, busy=s.busy, run_id=s.run_id, candidate_id=s.candidate_id,
                             since=s.since)]

    def close(self) -> None:
        close = getattr(self._trainer, "close", None)
        if callable(close):
            close()


class RayPoolTrainer:
    mode = "ray"

    def __init__(self, num_actors: int, *, use_gpus: bool = False, timeout_s: float | None = None,
                 address: str | None = None, make_pool: Callable[..., object] | None = None):
        """`make_pool(on_dispatch=...)` builds the pool (default: a RayTrainerPool of `num_actors`)."""
        if make_pool is None:
            from services.trainer_worker.pool import RayTrainerPool

            def make_pool(on_dispatch):
                return RayTrainerPool(num_actors, use_gpus=use_gpus, timeout_s=timeout_s, address=address,
                                      on_dispatch=on_dispatch)

        self._wave = threading.Lock()
        self._state = threading.Lock()
        self._on_start: tuple[str, OnStart] | None = None
        self._busy: dict[int, tuple[str, str, datetime]] = {}
        self._slot_of: dict[str, int] = {}
        self._pool = make_pool(on_dispatch=self._dispatched)
        # Asked once, while every actor is idle (an actor answers one call at a time, so never during jobs).
        self._described = {i: d for i, d in enumerate(self._pool.describe())}

    def _dispatched(self, info) -> None:
        with self._state:
            current = self._on_start
            self._busy[info.slot] = (current[0] if current else "", info.candidate_id, utcnow())
            self._slot_of[info.candidate_id] = info.slot
        if current is not None:
            current[1](info.candidate_id, f"ray-{info.slot}")

    def train(self, run_id: str, jobs: Sequence[TrainingJob], on_start: OnStart) -> Iterator[TrainingOutcome]:
        with self._wave:  # released when the generator finishes or is closed (an abandoned wave)
            self._on_start = (run_id, on_start)
            try:
                for result in self._pool.submit(jobs):
                    with self._state:
                        slot = self._slot_of.pop(result.candidate_id, None)
                        if slot is not None:
                            self._busy.pop(slot, None)
                    if result.status == "ok" and result.result is not None:
                        yield outcome_from_result(result.result, result.artifact_dir, result.attempts)
                    else:
                        yield TrainingOutcome(candidate_id=result.candidate_id, ok=False, attempts=result.attempts,
                                              error=f"{result.status}: {result.error or 'no detail'}")
            finally:
                with self._state:
                    self._on_start = None
                    self._busy.clear()
                    self._slot_of.clear()

    def workers(self) -> list[WorkerStatus]:
        with self._state:
            busy = dict(self._busy)
        out = []
        for slot, described in sorted(self._described.items()):
            run_id, candidate_id, since = busy.get(slot, (None, None, None))
            out.append(WorkerStatus(id=f"ray-{slot}", kind="ray_gpu" if described.get("gpu_ids") else "ray_cpu",
                                    busy=slot in busy, run_id=run_id or None, candidate_id=candidate_id, since=since,
                                    details={"pid": described.get("pid"), "gpu_ids": described.get("gpu_ids", [])}))
        return out

    def close(self) -> None:
        self._pool.close()
