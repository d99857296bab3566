"""One trainer interface for every entry point: `build_trainer(TrainerSettings(...))`.

```python
trainer = build_trainer(TrainerSettings(kind="batched", width=16))
for r in trainer.submit(jobs, on_start=lambda cid, worker: ..., progress=print):
    print(r.candidate_id, r.status, r.worker, r.result and r.result.timing.compiles)
trainer.status()   # GET /api/workers: busy, candidates, batch width, compiles, cache loads, last batch time
trainer.close()
```

Three kinds (docs/training.md, "Trainers"):

- `batched` (the default everywhere): a round's same-task candidates train together in one
  compiled program of `width` candidates (services/trainer_worker/batched), in a trainer process;
- `local`: one brax training per candidate (train_candidate), the reference path, in a trainer process;
- `ray`: Ray actors (one per GPU, else per CPU); each receives a same-task batch and trains it with
  the batched program at a fixed width (services.trainer_worker.ray_trainer).

Every kind holds every candidate to a wall-clock limit (`time_limit_s`, or the job's `timeout_s`),
never runs training in the caller's process, gives every job exactly one PoolResult, and gives its
trainers an allowlisted environment (services.trainer_worker.worker_env).
"""

from __future__ import annotations

import collections
import math
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from datetime import UTC, datetime
from typing import Annotated, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.trainer_worker import artifacts, worker_env
from services.trainer_worker.compilation_cache import default_cache_dir
from services.trainer_worker.job import TrainingJob
from services.trainer_worker.pool_result import PoolResult
from services.trainer_worker.progress import ProgressFn
from services.trainer_worker.trainer_messages import ProgramCall, TrainRequest
from services.trainer_worker.trainer_process import (
    EXITED,
    TIMEOUT,
    TrainerProcess,
    TrainerProcessError,
    child_environment,
)

OnStart = Callable[[str, str], None]  # (candidate id, worker id), when a worker takes the candidate
Kind = Literal["batched", "local", "ray"]
DEFAULT_TIME_LIMIT_S = 6 * 3600.0  # a paper-budget ant trains in minutes on a GPU, hours on a CPU

PositiveInt = Annotated[int, Field(ge=1)]
PositiveFloat = Annotated[float, Field(gt=0)]
# Fields that only the Ray trainer reads; setting one for another kind is a mistake worth naming.
RAY_ONLY = ("workers", "use_gpus", "ray_address", "gpus_per_actor", "cpus_per_actor", "memory_fraction",
            "ray_num_cpus", "ray_num_gpus")


class TrainerSettings(BaseModel):
    """How candidates are trained. Every field is validated; errors name the field, the value and the rule."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Kind = Field("batched", description="batched (default), local (one brax training per candidate) or ray")
    width: PositiveInt | None = Field(
        None, description="candidates per compiled program; None: a group's size (batched) or ceil(candidates / "
                          "actors) (ray). Pin it (e.g. 16, or 16 / actors on Ray) so that shrinking rounds, retries "
                          "and re-dispatched candidates reuse one executable")
    time_limit_s: PositiveFloat = Field(
        DEFAULT_TIME_LIMIT_S, description="wall-clock limit per candidate, compilation included; a job's timeout_s "
                                          "overrides it; a batch trains under the largest limit of its candidates")
    max_attempts: PositiveInt = Field(3, description="attempts per candidate when its trainer process or actor dies")
    retry_timeouts: bool = Field(False, description="give a timed-out candidate another attempt (up to max_attempts)")
    compilation_cache_dir: str | None = Field(
        None, description="persistent JAX compilation cache shared by every trainer; None: $D2C_JAX_CACHE_DIR, else "
                          "~/.cache/d2c/jax-compilation")
    eval_batch: PositiveInt | None = Field(None, description="batched: evaluation runs done at once (lower it to "
                                                             "bound GPU memory); None: all")
    segmented: bool = Field(
        False, description="batched: train epoch by epoch with a checkpoint per candidate after each (a killed run's "
                           "rerun continues every candidate from its last segment; curve points stream live). "
                           "Jobs with a halving step target and candidates with a checkpoint train segmented anyway")
    pass_env: tuple[str, ...] = Field(
        (), description="extra environment variable names trainers may see besides the allowlist "
                        "(services.trainer_worker.worker_env); credential-looking names are refused")
    start_timeout_s: PositiveFloat = Field(
        600.0, description="how long a trainer process may take to start (imports), and how long Ray jobs may wait "
                           "with no actor up before they fail")
    # ---- ray only --------------------------------------------------------------------------------------
    workers: PositiveInt | None = Field(None, description="ray: actors; None: one per GPU of the cluster, else "
                                                          "one per cpus_per_actor CPUs")
    use_gpus: bool | None = Field(None, description="ray: actors take GPUs; None: if the cluster has any")
    ray_address: str | None = Field(None, description="ray: HOST:PORT of the cluster's GCS, 'auto' or 'local' (a "
                                                      "private runtime); None: $D2C_RAY_ADDRESS, then $RAY_ADDRESS, "
                                                      "then 'local'")
    gpus_per_actor: Annotated[float, Field(gt=0, le=8)] = 1.0
    cpus_per_actor: PositiveFloat = 1.0
    memory_fraction: Annotated[float, Field(gt=0, le=1)] | None = Field(
        None, description="ray GPU actors: a fixed preallocated share of the card; None: allocate on demand")
    ray_num_cpus: Annotated[int, Field(ge=0)] | None = Field(None, description="ray, private runtime: CPUs it "
                                                                               "offers; None: Ray's count")
    ray_num_gpus: Annotated[int, Field(ge=0)] | None = Field(None, description="ray, private runtime: GPUs it "
                                                                               "offers; None: Ray's count")

    @field_validator("pass_env")
    @classmethod
    def _pass_env(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(worker_env.check_extra_names(value))

    @field_validator("ray_address")
    @classmethod
    def _address(cls, value: str | None) -> str | None:
        if value is None:
            return None
        from services.trainer_worker.pool import ray_address

        return ray_address(value)

    @model_validator(mode="after")
    def _fields_of_the_kind(self):
        if self.kind != "ray":
            misplaced = [f"{name}={getattr(self, name)!r}" for name in RAY_ONLY if name in self.model_fields_set]
            if misplaced:
                raise ValueError(f"{', '.join(misplaced)}: Ray settings, but kind={self.kind!r}; they apply to "
                                 "kind='ray' only")
        if self.kind == "local" and self.width is not None:
            raise ValueError(f"width={self.width}: kind='local' trains one candidate per brax training; width "
                             "applies to kind='batched' and kind='ray'")
        return self

    def limit_of(self, job: TrainingJob) -> float:
        """A job's wall-clock limit: its own timeout_s, else time_limit_s."""
        return float(job.timeout_s or self.time_limit_s)

    def cache_dir(self) -> str:
        return str(self.compilation_cache_dir or default_cache_dir())


class WorkerStatus(BaseModel):
    """One worker as GET /api/workers shows it."""

    id: str
    kind: Literal["batched", "local", "ray_cpu", "ray_gpu"]
    busy: bool = False
    candidate_ids: list[str] = []  # what it trains now
    since: datetime | None = None  # when it took them
    batch_width: int | None = None  # the width of its current (else last) program; None: train_candidate
    compiles: int = 0  # XLA compilations of its program calls so far (this trainer's lifetime)
    cache_loads: int = 0  # executables it loaded from the persistent compilation cache instead
    batches: int = 0  # program calls (local: trainings) it completed
    last_batch_train_time_s: float | None = None  # compile + run seconds of its last program call
    pid: int | None = None
    gpu_ids: list[str] = []
    restarts: int = 0  # trainer processes restarted / actors replaced (time limits, deaths)


class Trainer(Protocol):
    def submit(self, jobs: Sequence[TrainingJob], *, on_start: OnStart | None = None,
               progress: ProgressFn | None = None) -> Iterator[PoolResult]:
        """One PoolResult per job, in completion order; never a job dropped."""
        ...

    def status(self) -> list[WorkerStatus]:
        ...

    def close(self) -> None:
        ...


def check_unique(jobs: Sequence[TrainingJob]) -> None:
    seen: set[str] = set()
    for job in jobs:
        if job.candidate_id in seen:
            raise ValueError(f"candidate_id {job.candidate_id!r} appears twice in one submission; ids must be unique")
        seen.add(job.candidate_id)


class WorkerStats:
    """A worker's live WorkerStatus, updated by the submitting thread and read by status() from any thread."""

    def __init__(self, worker_id: str, kind: str):
        self._lock = threading.Lock()
        self._status = WorkerStatus(id=worker_id, kind=kind)

    def taking(self, candidate_ids: Sequence[str], width: int | None = None) -> None:
        """A new batch: these candidates replace whatever the worker held."""
        with self._lock:
            s = self._status
            s.candidate_ids, s.busy, s.since = list(candidate_ids), True, datetime.now(UTC)
            if width is not None:
                s.batch_width = width

    def adding(self, candidate_id: str) -> None:
        """One more candidate of the batch being handed to the worker (Ray dispatches them one by one)."""
        with self._lock:
            s = self._status
            if not s.busy:
                s.candidate_ids, s.busy, s.since = [], True, datetime.now(UTC)
            if candidate_id not in s.candidate_ids:
                s.candidate_ids.append(candidate_id)

    def finished(self, candidate_id: str) -> None:
        with self._lock:
            s = self._status
            s.candidate_ids = [c for c in s.candidate_ids if c != candidate_id]
            if not s.candidate_ids:
                s.busy, s.since = False, None

    def idle(self) -> None:
        with self._lock:
            self._status.candidate_ids, self._status.busy, self._status.since = [], False, None

    def program_call(self, call: ProgramCall) -> None:
        with self._lock:
            s = self._status
            s.compiles += call.compiles
            s.cache_loads += call.cache_loads
            s.batches += 1
            s.last_batch_train_time_s = call.train_time_s
            s.batch_width = call.width

    def update(self, **fields) -> None:
        with self._lock:
            for name, value in fields.items():
                setattr(self._status, name, value)

    def restarted(self) -> None:
        with self._lock:
            self._status.restarts += 1

    def snapshot(self) -> WorkerStatus:
        with self._lock:
            return self._status.model_copy(deep=True)


# ---- the trainer-process kinds -----------------------------------------------------------------------------
class CheckedSubmit:
    """`submit` refuses a list with a candidate id twice, then hands it to the trainer's `_submit`."""

    def submit(self, jobs: Sequence[TrainingJob], *, on_start: OnStart | None = None,
               progress: ProgressFn | None = None) -> Iterator[PoolResult]:
        jobs = list(jobs)
        check_unique(jobs)
        return self._submit(jobs, on_start, progress)

    def _submit(self, jobs: list[TrainingJob], on_start: OnStart | None,
                progress: ProgressFn | None) -> Iterator[PoolResult]:
        raise NotImplementedError


class ProcessTrainer(CheckedSubmit):
    """BatchedTrainer and LocalTrainer: one long-lived trainer process (services.trainer_worker.trainer_process).

    A candidate past its limit is ended by killing the process's group; the candidates of that batch
    without a completed result.json come back `timeout` ("time limit: training exceeded N s"), and the
    rest of the submission trains in a fresh process. A batch trains under the largest limit of its
    candidates (they train together). A process that dies (OOM, segfault) costs the candidates it was
    training one attempt each; they are trained again in a fresh process up to max_attempts.
    Submissions from several threads take turns.
    """

    kind: Literal["batched", "local"]

    def __init__(self, settings: TrainerSettings | None = None, *, environ: Mapping[str, str] | None = None):
        settings = settings if settings is not None else TrainerSettings(kind=self.kind)
        if settings.kind != self.kind:
            raise ValueError(f"{type(self).__name__} takes settings of kind {self.kind!r}, got kind={settings.kind!r} "
                             "(build_trainer picks the class from settings.kind)")
        self.settings = settings
        self.worker_id = f"{self.kind}-0"
        self._environ = environ  # None: os.environ as it is when a trainer process starts
        self._process: TrainerProcess | None = None
        self._turn = threading.Lock()
        self._stats = WorkerStats(self.worker_id, self.kind)
        self._closed = False

    # ---- the process --------------------------------------------------------------------------------------
    def _ready_process(self) -> TrainerProcess:
        if self._closed:
            raise TrainerProcessError("the trainer was closed")
        if self._process is not None and self._process.alive():
            return self._process
        if self._process is not None:
            self._end_process()
        env = child_environment(self._environ, extra=self.settings.pass_env,
                                compilation_cache_dir=self.settings.cache_dir())
        process = TrainerProcess(env, start_timeout_s=self.settings.start_timeout_s, name=self.worker_id)
        process.start()
        self._process = process
        self._stats.update(pid=process.pid)
        return process

    def _end_process(self) -> None:
        if self._process is not None:
            self._process.kill()
            self._process = None
            self._stats.update(pid=None)
            self._stats.restarted()

    @property
    def pid(self) -> int | None:
        """The trainer process's pid (None until the first submission starts it)."""
        return self._process.pid if self._process is not None and self._process.alive() else None

    def describe(self) -> dict:
        """The trainer process's pid and the variable names it sees (os.environ and /proc/<pid>/environ)."""
        with self._turn:
            return self._ready_process().describe()

    # ---- jobs -------------------------------------------------------------------------------------------------
    def _submit(self, jobs: list[TrainingJob], on_start: OnStart | None,
                progress: ProgressFn | None) -> Iterator[PoolResult]:
        with self._turn:
            pending = {job.candidate_id: job for job in jobs}
            attempts = dict.fromkeys(pending, 0)
            while pending:
                try:
                    process = self._ready_process()
                except TrainerProcessError as exc:
                    for job in list(pending.values()):
                        del pending[job.candidate_id]
                        yield self._outcome(job, attempts, "failed", f"no trainer process: {exc}")
                    return
                yield from self._one_request(process, pending, attempts, on_start, progress)

    def _one_request(self, process: TrainerProcess, pending: dict[str, TrainingJob], attempts: dict[str, int],
                     on_start: OnStart | None, progress: ProgressFn | None) -> Iterator[PoolResult]:
        """Send the pending jobs to the process and follow its messages until it is done, past a limit, or dead."""
        s = self.settings

        def idle_limit() -> float:
            # Until the process announces a batch it checks and prepares: bounded by the largest limit.
            return max(s.limit_of(job) for job in pending.values())

        in_flight: list[str] = []
        taken: set[str] = set()  # candidates this request took: an attempt each, however often announced
        limit = idle_limit()
        deadline = time.monotonic() + limit
        request_error: str | None = None
        finished = False
        try:
            try:
                process.train(TrainRequest(kind=self.kind, jobs=list(pending.values()), width=s.width,
                                           eval_batch=s.eval_batch, compilation_cache_dir=s.cache_dir(),
                                           segmented=s.segmented, cwd=os.getcwd()))
            except OSError:  # it died between requests: the same as dying while preparing this one
                death = f"{process.exit_description()}{process.stderr_tail()}"
                self._end_process()
                yield from self._died([], pending, attempts, death)
                return
            while True:
                message = process.next_message(deadline - time.monotonic())
                if message is TIMEOUT:
                    self._end_process()
                    yield from self._timed_out(in_flight, pending, attempts, limit)
                    return
                if message is EXITED:
                    death = f"{process.exit_description()}{process.stderr_tail()}"
                    self._end_process()
                    yield from self._died(in_flight, pending, attempts, death)
                    return
                if message.type == "batch":
                    in_flight = [c for c in message.candidate_ids if c in pending]
                    fresh = [c for c in in_flight if c not in taken]  # a fallback re-announces its batch
                    taken.update(fresh)
                    for cid in fresh:
                        attempts[cid] += 1
                    self._stats.taking(in_flight, message.width)
                    if on_start is not None:
                        for cid in fresh:
                            on_start(cid, self.worker_id)
                    limit = max((s.limit_of(pending[c]) for c in in_flight), default=limit)
                    deadline = time.monotonic() + limit
                elif message.type == "progress":
                    if progress is not None:
                        progress(message.event)
                elif message.type == "call":
                    self._stats.program_call(message)
                elif message.type == "result":
                    job = pending.pop(message.result.candidate_id, None)
                    if job is None:  # not one of ours (or answered twice): nothing to report
                        continue
                    self._stats.finished(job.candidate_id)
                    if in_flight and not any(c in pending for c in in_flight) and pending:
                        in_flight, limit = [], idle_limit()  # the batch is done: the next one is being prepared
                        deadline = time.monotonic() + limit
                    yield message.result.model_copy(update={"attempts": max(attempts[job.candidate_id], 1),
                                                            "worker": self.worker_id})
                elif message.type == "error":
                    request_error = message.message
                elif message.type == "done":
                    finished = True
                    break
        finally:
            if not finished:  # limit, death, or the caller stopped iterating: the process's state is unknown
                self._end_process()
            self._stats.idle()
        for job in list(pending.values()):  # the process finished without answering for these: never dropped
            del pending[job.candidate_id]
            yield self._outcome(job, attempts, "failed", request_error or "the trainer process returned no result "
                                                                          "for this candidate")

    def _outcome(self, job: TrainingJob, attempts: dict[str, int], status: str, error: str) -> PoolResult:
        return PoolResult(candidate_id=job.candidate_id, status=status, attempts=max(attempts[job.candidate_id], 1),
                          artifact_dir=job.artifact_dir, error=error[:4000], worker=self.worker_id)

    def _finished_on_disk(self, job: TrainingJob, attempts: dict[str, int]) -> PoolResult | None:
        done = artifacts.completed_result(job.artifact_dir, job.fingerprint())
        if done is None:
            return None
        return PoolResult(candidate_id=job.candidate_id, status="ok", attempts=max(attempts[job.candidate_id], 1),
                          artifact_dir=job.artifact_dir, result=done, worker=self.worker_id)

    def _timed_out(self, in_flight: list[str], pending: dict[str, TrainingJob], attempts: dict[str, int],
                   limit: float) -> Iterator[PoolResult]:
        ids = [c for c in in_flight if c in pending]
        preparing = not ids
        if preparing:  # past the limit before any batch started: every pending job was waiting on it
            ids = list(pending)
            for cid in ids:
                attempts[cid] += 1
        for cid in ids:
            job = pending[cid]
            done = self._finished_on_disk(job, attempts)
            if done is None and self.settings.retry_timeouts and attempts[cid] < self.settings.max_attempts:
                continue  # stays pending: the next request retries it
            del pending[cid]
            if done is not None:
                yield done
            else:
                where = "while the batch was being checked and prepared" if preparing else "in its batch"
                yield self._outcome(job, attempts, "timeout",
                                    f"time limit: training exceeded {limit:g} s ({where}, attempt {attempts[cid]}); "
                                    "the trainer process was ended (process group killed)")

    def _died(self, in_flight: list[str], pending: dict[str, TrainingJob], attempts: dict[str, int],
              death: str) -> Iterator[PoolResult]:
        ids = [c for c in in_flight if c in pending]
        if not ids:  # died outside a batch (e.g. while checking): that costs every pending job an attempt
            ids = list(pending)
            for cid in ids:
                attempts[cid] += 1
        for cid in ids:
            job = pending[cid]
            done = self._finished_on_disk(job, attempts)
            if done is None and attempts[cid] < self.settings.max_attempts:
                continue  # trained again in a fresh process
            del pending[cid]
            yield done or self._outcome(job, attempts, "failed", f"the trainer process died in each of "
                                                                 f"{attempts[cid]} attempts; last: {death}")

    def status(self) -> list[WorkerStatus]:
        return [self._stats.snapshot()]

    def close(self) -> None:
        self._closed = True
        process, self._process = self._process, None
        if process is not None:
            process.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class BatchedTrainer(ProcessTrainer):
    """Same-task candidates train together in one compiled program of `width` (docs/batched-training.md)."""

    kind = "batched"


class LocalTrainer(ProcessTrainer):
    """One brax training per candidate (train_candidate): the reference path."""

    kind = "local"


def plan_batches(jobs: Sequence[TrainingJob], actors: int,
                 width: int | None = None) -> list[tuple[list[TrainingJob], int]]:
    """Ray: (batch, program width) pairs. Jobs group by (task, resolved budget); each group is cut into
    batches of `width` (default ceil(group size / actors): one batch per actor); a short batch is padded
    to the width by the trainer, so every batch of a group is the same program shape."""
    groups: dict[tuple, list[TrainingJob]] = collections.OrderedDict()
    for job in jobs:
        try:
            key: tuple = (job.task, job.hyperparams().model_dump_json())
        except ValueError:  # an impossible budget: alone, so the trainer rejects it with its own message
            key = (job.task, "unresolvable", job.candidate_id)
        groups.setdefault(key, []).append(job)
    batches = []
    for group in groups.values():
        w = width or max(1, math.ceil(len(group) / max(actors, 1)))
        batches.extend((group[i:i + w], w) for i in range(0, len(group), w))
    return batches


def build_trainer(settings: TrainerSettings | None = None) -> Trainer:
    """The trainer `settings.kind` names (default: batched)."""
    settings = settings if settings is not None else TrainerSettings()
    if settings.kind == "batched":
        return BatchedTrainer(settings)
    if settings.kind == "local":
        return LocalTrainer(settings)
    from services.trainer_worker.ray_trainer import RayTrainer

    return RayTrainer(settings)


def __getattr__(name: str):
    if name == "RayTrainer":  # imported lazily: it brings Ray in
        from services.trainer_worker.ray_trainer import RayTrainer

        return RayTrainer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
