"""Train one TrainRequest in this process, reporting every step as a trainer message.

Runs inside a trainer process (services.trainer_worker.trainer_process) or a Ray trainer actor
(services.trainer_worker.pool.TrainerActor), never in the caller's process: this is where
LLM-written reward code executes. The caller sees only messages (trainer_messages): `batch` when
candidates start, `progress`, `call` per program call, and exactly one `result` per job.

The batched path (docs/training.md, "Trainers"):

1. every job is checked (batched.runner.check_batch): a refused one comes back `rejected` with the
   reason, and the others go on;
2. a job whose folder already holds its completed result comes back `ok` without training;
3. the rest are grouped by (task, resolved budget); each group trains in program calls of `width`
   candidates (default: the group's size) with one reward table for the whole group, so every call
   of a group is the same program;
4. a chunk trains segmented (batched/segmented.py: a checkpoint per segment) when asked, when its
   jobs have a `stop_at_steps` (a halving rung: they come back `ok` with `partial`, not `result`), or
   when a candidate has a checkpoint to continue from (a killed run's rerun, a rung's survivor);
5. candidates that trained to non-finite values come back `failed` with the reason, the others of
   their call `ok`; any other failure of a call (or of the checks themselves) trains that call's
   candidates one by one with train_candidate, each with its own outcome.
"""

from __future__ import annotations

import logging
import os
import time
import traceback
from collections.abc import Callable, Sequence

from services.trainer_worker.errors import CandidateRejected
from services.trainer_worker.job import TrainingJob
from services.trainer_worker.pool_result import PartialTraining, PoolResult
from services.trainer_worker.trainer_messages import (
    BatchStarted,
    Message,
    ProgramCall,
    ProgressMessage,
    ResultMessage,
    TrainRequest,
)

log = logging.getLogger(__name__)
Emit = Callable[[Message], None]


def run_request(request: TrainRequest, emit: Emit) -> None:
    """Train the request's jobs; every job's outcome is emitted (never raised)."""
    if request.cwd:
        os.chdir(request.cwd)
    if request.kind == "local":
        for job in request.jobs:
            train_one(job, emit, request.compilation_cache_dir)
    else:
        run_batched(request.jobs, emit, width=request.width, eval_batch=request.eval_batch,
                    compilation_cache_dir=request.compilation_cache_dir, segmented=request.segmented)


def _result(job: TrainingJob, **fields) -> ResultMessage:
    return ResultMessage(result=PoolResult(candidate_id=job.candidate_id, attempts=1, artifact_dir=job.artifact_dir,
                                           **fields))


def _rejected(job: TrainingJob, exc: CandidateRejected) -> ResultMessage:
    return _result(job, status="rejected", error=exc.message, rejected_part=exc.part, issues=exc.issues)


def train_one(job: TrainingJob, emit: Emit, compilation_cache_dir: str | None = None) -> None:
    """One candidate with train_candidate (brax's PPO/SAC): the reference path, and the batched path's fallback."""
    from services.trainer_worker.batched.compile_count import CompileCounter
    from services.trainer_worker.pool import run_job
    from services.trainer_worker.training import train_candidate

    def progress(event) -> None:
        emit(ProgressMessage(event=event))

    emit(BatchStarted(candidate_ids=[job.candidate_id], width=None))
    started = time.perf_counter()
    with CompileCounter() as counter:
        outcome = run_job(job, lambda j: train_candidate(j, progress, compilation_cache_dir=compilation_cache_dir))
    if outcome.status == "ok":
        emit(ProgramCall(candidate_ids=[job.candidate_id], width=None, compiles=counter.compiles(),
                         cache_loads=counter.cache_loads(), train_time_s=time.perf_counter() - started))
    emit(ResultMessage(result=outcome))


def run_batched(jobs: Sequence[TrainingJob], emit: Emit, *, width: int | None = None, eval_batch: int | None = None,
                compilation_cache_dir: str | None = None, segmented: bool = False) -> None:
    """The batched path of the module docstring."""
    from services.trainer_worker import artifacts, brax_compat, training
    from services.trainer_worker.batched import runner
    from shared.tasks import get_task

    started = time.perf_counter()
    try:
        prepared, rejected = runner.check_batch(jobs, width=width)
    except Exception:  # a failure of the checks themselves, not a refusal: each job on its own
        log.warning("checking the batch failed; training its %d jobs one by one:\n%s", len(jobs),
                    traceback.format_exc())
        for job in jobs:
            train_one(job, emit, compilation_cache_dir)
        return
    for job in jobs:
        if job.candidate_id in rejected:
            emit(_rejected(job, rejected[job.candidate_id]))
    todo = []
    for p in prepared:
        done = artifacts.completed_result(p.job.artifact_dir, p.fingerprint)
        if done is not None:
            emit(_result(p.job, status="ok", result=done))
        else:
            todo.append(p)
    if not todo:
        return
    training.configure_compilation_cache(compilation_cache_dir)
    brax_compat.install()

    def progress(event) -> None:
        emit(ProgressMessage(event=event))

    for (task_name, _, _), group in runner.groups_of(todo).items():
        try:
            table = runner.table_for(get_task(task_name), group)
        except Exception:
            log.warning("building the reward table of %s failed; training its %d jobs one by one:\n%s", task_name,
                        len(group), traceback.format_exc())
            for p in group:
                train_one(p.job, emit, compilation_cache_dir)
            continue
        w = width or len(group)
        chunks = [(stop, same[i:i + w]) for stop, same in runner.stops_of(group).items() for i in range(0, len(same), w)]
        for stop, chunk in chunks:
            emit(BatchStarted(candidate_ids=[p.job.candidate_id for p in chunk], width=w))
            try:
                results, diverged, timing = runner.train_any_chunk(chunk, table, w, eval_batch, progress, started,
                                                                   segmented=segmented, stop_at_steps=stop)
            except Exception:  # a batch-level failure (e.g. out of memory at this width): one by one
                log.warning("the batched program of %s failed; training its %d candidates one by one:\n%s",
                            task_name, len(chunk), traceback.format_exc())
                for p in chunk:
                    train_one(p.job, emit, compilation_cache_dir)
                continue
            emit(ProgramCall(candidate_ids=[p.job.candidate_id for p in chunk], width=w,
                             compiles=timing.compiles or 0, cache_loads=timing.cache_loads or 0,
                             train_time_s=timing.compile_s + timing.run_s))
            for p, result in zip(chunk, results, strict=True):
                if isinstance(result, PartialTraining):  # stopped at its rung; its checkpoint stays
                    emit(_result(p.job, status="ok", partial=result))
                elif result is None:
                    why = diverged.get(p.job.candidate_id, "non-finite values")
                    emit(_result(p.job, status="failed",
                                 error=why if why.startswith("training diverged") else f"training diverged: {why}"))
                else:
                    emit(_result(p.job, status="ok", result=result))
