"""The write side of experiments in the run database: the experiment row, its searches, its retrainings.

Each method is one transaction, committed before it returns. Searches are ordinary rows of `runs`
(so the API and the dashboard show them), owned while they run the way the service's executor owns
its runs: an owner id `host:pid:exp-…` and a heartbeat, so neither a `d2c serve` on the same
database nor a second `d2c experiment` takes over a live search, and either may continue one whose
process is gone.
"""

from __future__ import annotations

import os
import socket
import threading
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.orm import Session

from services.orchestrator.engine.ports import TrainingOutcome
from services.orchestrator.engine.spec import RunSpec
from services.orchestrator.experiments.spec import ExperimentSpec
from services.orchestrator.service.executor import pid_alive
from services.orchestrator.storage.database import Database
from services.orchestrator.storage.projection import relative_artifact_dir
from services.orchestrator.storage.runs import RunStore, add_event
from services.orchestrator.storage.states import RunState, check_run_transition
from services.orchestrator.storage.tables import (
    Experiment,
    ExperimentSearch,
    ExperimentState,
    ExperimentTraining,
    Run,
    TrainingState,
    utcnow,
)
from services.orchestrator.storage.upsert import upsert
from services.trainer_worker.job import TrainingJob


class ExperimentBusy(RuntimeError):
    """A search of the experiment is being advanced by another live process."""


class SpecMismatch(ValueError):
    """A rerun with a spec other than the stored one; names the fields that differ."""


def new_owner() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:exp-{uuid.uuid4().hex[:8]}"


@dataclass(frozen=True)
class PlannedTraining:
    """One retraining row to be: where it sits in the experiment and the job that produces it."""

    slot: str
    task: str
    kind: str  # final, crossover
    method: str | None
    morphology: str
    reward: str
    search_seed: int
    source_candidate_id: str | None
    repeat: int
    job: TrainingJob

    @property
    def job_sha256(self) -> str:
        return self.job.fingerprint()


def _differences(stored: dict, wanted: dict) -> list[str]:
    return [f"{k}: stored {stored.get(k)!r}, given {wanted.get(k)!r}" for k in sorted(set(stored) | set(wanted))
            if stored.get(k) != wanted.get(k)]


class ExperimentStore:
    def __init__(self, db: Database, lease_s: float = 30.0):
        self.db = db
        self.lease_s = lease_s
        self.runs = RunStore(db)

    # ---- the experiment ------------------------------------------------------------------------
    def open(self, experiment_id: str, spec: ExperimentSpec) -> bool:
        """Create the experiment, or take up a stored one with the same spec; True when created."""
        now = utcnow()
        with self.db.write() as session:
            row = session.scalars(sa.select(Experiment).where(Experiment.id == experiment_id)
                                  .with_for_update()).one_or_none()
            if row is None:
                session.add(Experiment(id=experiment_id, name=spec.name, state=ExperimentState.RUNNING,
                                       stage="search", spec=spec.model_dump(mode="json"), executions=1,
                                       created_at=now, updated_at=now))
                return True
            stored = ExperimentSpec.model_validate(row.spec)
            diff = _differences(stored.identity(), spec.identity())
            if diff:
                raise SpecMismatch(f"experiment {experiment_id!r} was started with another spec ({'; '.join(diff)})"
                                   "; rerun it with the stored spec, or start a new experiment")
            row.spec = spec.model_dump(mode="json")  # the trainer of this execution
            row.state = ExperimentState.RUNNING
            row.error = None
            row.finished_at = None
            row.executions += 1
            row.updated_at = now
            return False

    def spec(self, experiment_id: str) -> ExperimentSpec | None:
        with self.db.read() as session:
            row = session.get(Experiment, experiment_id)
        return None if row is None else ExperimentSpec.model_validate(row.spec)

    def ids(self) -> list[str]:
        with self.db.read() as session:
            return list(session.scalars(sa.select(Experiment.id).order_by(Experiment.created_at, Experiment.id)))

    def set_stage(self, experiment_id: str, stage: str) -> None:
        with self.db.write() as session:
            session.execute(sa.update(Experiment).where(Experiment.id == experiment_id)
                            .values(stage=stage, updated_at=utcnow()))

    def finish(self, experiment_id: str, state: ExperimentState, error: str | None = None) -> None:
        now = utcnow()
        with self.db.write() as session:
            session.execute(sa.update(Experiment).where(Experiment.id == experiment_id).values(
                state=state, error=error, updated_at=now,
                finished_at=now if state is ExperimentState.SUCCEEDED else None,
                **({"stage": "done"} if state is ExperimentState.SUCCEEDED else {})))

    # ---- searches ------------------------------------------------------------------------------
    def _orphan(self, owner: str | None, heartbeat: datetime | None) -> bool:
        """As the service's executor decides: no owner, a dead process on this host, or a stale heartbeat."""
        if owner is None:
            return True
        host, _, rest = owner.partition(":")
        pid_text = rest.partition(":")[0]
        if host == socket.gethostname() and pid_text.isdigit():
            pid = int(pid_text)
            if pid == os.getpid() or not pid_alive(pid):  # this process: an earlier runner that is done
                return True
        return heartbeat is None or heartbeat < utcnow() - timedelta(seconds=self.lease_s)

    @staticmethod
    def _walk(session: Session, run: Run, path: Iterable[RunState], **event: object) -> None:
        """Move a run along `path`, every step one the run life cycle allows, each with its event."""
        for wanted in path:
            check_run_transition(run.id, run.state, wanted)
            add_event(session, run.id, "state", {"state": wanted.value, "from": run.state.value, **event})
            run.state = wanted

    def open_search(self, experiment_id: str, task: str, method: str, seed: int, run_id: str, run_spec: RunSpec,
                    candidate_budget: int, owner: str) -> bool:
        """Register the search and own its run; False when the run already succeeded (nothing to do)."""
        now = utcnow()
        with self.db.write() as session:
            run = session.scalars(sa.select(Run).where(Run.id == run_id).with_for_update()).one_or_none()
            if run is None:
                run = Run(id=run_id, state=RunState.QUEUED, task=run_spec.task, method=run_spec.method.value,
                          rounds=run_spec.rounds, designs=run_spec.designs, rewards=run_spec.rewards,
                          budget=run_spec.budget, llm=run_spec.llm, seed=run_spec.seed,
                          spec=run_spec.model_dump(mode="json"), candidate_budget=candidate_budget,
                          candidates_done=0, candidates_failed=0, cancel_requested=False, executions=0, version=1,
                          created_at=now, updated_at=now)
                session.add(run)
                session.flush()
                add_event(session, run_id, "state", {"state": RunState.QUEUED.value, "experiment": experiment_id})
                path: list[RunState] = [RunState.RUNNING]
            else:
                stored = RunSpec.model_validate(run.spec)
                if stored != run_spec:
                    raise SpecMismatch(f"run {run_id!r} exists with another specification: "
                                       f"{'; '.join(_differences(stored.model_dump(), run_spec.model_dump()))}")
                if run.state is RunState.SUCCEEDED:
                    self._link(session, experiment_id, task, method, seed, run_id, now)
                    return False
                if run.state.active and run.owner != owner and not self._orphan(run.owner, run.heartbeat_at):
                    raise ExperimentBusy(f"search run {run_id!r} is {run.state.value} under {run.owner} (heartbeat "
                                         f"{run.heartbeat_at.isoformat() if run.heartbeat_at else 'never'}); wait "
                                         "for it or stop that process")
                path = {RunState.QUEUED: [RunState.RUNNING],
                        RunState.RUNNING: [RunState.QUEUED, RunState.RUNNING],
                        RunState.CANCELLING: [RunState.CANCELLED, RunState.QUEUED, RunState.RUNNING],
                        RunState.FAILED: [RunState.QUEUED, RunState.RUNNING],
                        RunState.CANCELLED: [RunState.QUEUED, RunState.RUNNING]}[run.state]
            self._walk(session, run, path, experiment=experiment_id, executor=owner)
            run.owner = owner
            run.heartbeat_at = now
            run.executions += 1
            run.cancel_requested = False
            run.error = None
            run.finished_at = None
            run.started_at = run.started_at or now
            run.updated_at = now
            run.version += 1
            self._link(session, experiment_id, task, method, seed, run_id, now)
        return True

    @staticmethod
    def _link(session: Session, experiment_id: str, task: str, method: str, seed: int, run_id: str,
              now: datetime) -> None:
        upsert(session, ExperimentSearch, {"experiment_id": experiment_id, "task": task, "method": method,
                                           "seed": seed, "run_id": run_id, "created_at": now},
               keys=("experiment_id", "task", "method", "seed"), update=())

    def heartbeat(self, owner: str, run_id: str, every_s: float | None = None) -> _Heartbeat:
        return _Heartbeat(self.runs, owner, run_id, every_s if every_s is not None else self.lease_s / 3)

    # ---- retrainings ---------------------------------------------------------------------------
    def plan(self, experiment_id: str, planned: list[PlannedTraining], artifact_root: Path) -> None:
        """Insert the rows not stored yet (pending); a row whose job another row already trained gets its result."""
        now = utcnow()
        with self.db.write() as session:
            rows = session.execute(sa.select(ExperimentTraining.slot, ExperimentTraining.job_sha256,
                                             ExperimentTraining.candidate_id)
                                   .where(ExperimentTraining.experiment_id == experiment_id)
                                   .order_by(ExperimentTraining.id)).all()
            stored = {r.slot: r.job_sha256 for r in rows}
            trained_as: dict[str, str] = {}  # job sha256 -> the candidate id its one training has
            for r in rows:
                trained_as.setdefault(r.job_sha256, r.candidate_id)
            for p in planned:
                sha = p.job_sha256
                if p.slot in stored:
                    if stored[p.slot] != sha:
                        raise SpecMismatch(f"retraining {p.slot!r} is stored with another job (sha256 "
                                           f"{stored[p.slot][:12]}, planned {sha[:12]}): the experiment's searches "
                                           "changed since it was planned")
                    continue
                job = p.job
                session.add(ExperimentTraining(
                    experiment_id=experiment_id, slot=p.slot, task=p.task, kind=p.kind, method=p.method,
                    morphology=p.morphology, reward=p.reward, search_seed=p.search_seed,
                    source_candidate_id=p.source_candidate_id, repeat=p.repeat, seed=job.seed,
                    params=list(job.params or []), reward_source=job.reward_source, job_sha256=sha,
                    candidate_id=trained_as.setdefault(sha, job.candidate_id), state=TrainingState.PENDING, metrics={}, attempts=0,
                    artifact_dir=relative_artifact_dir(job.artifact_dir, artifact_root), created_at=now))
                stored[p.slot] = sha
            session.flush()
            finished = list(session.scalars(sa.select(ExperimentTraining).where(
                ExperimentTraining.experiment_id == experiment_id,
                ExperimentTraining.state != TrainingState.PENDING)))
            for row in finished:  # identical jobs are one training: share a result that exists
                self._share(session, experiment_id, row)

    @staticmethod
    def _share(session: Session, experiment_id: str, row: ExperimentTraining) -> None:
        session.execute(sa.update(ExperimentTraining).where(
            ExperimentTraining.experiment_id == experiment_id, ExperimentTraining.job_sha256 == row.job_sha256,
            ExperimentTraining.state == TrainingState.PENDING).values(
            state=row.state, s=row.s, s_3d=row.s_3d, metrics=row.metrics, error=row.error, attempts=row.attempts,
            artifact_dir=row.artifact_dir, candidate_id=row.candidate_id, finished_at=row.finished_at))

    def training_states(self, experiment_id: str) -> dict[str, TrainingState]:
        with self.db.read() as session:
            return dict(session.execute(sa.select(ExperimentTraining.slot, ExperimentTraining.state)
                                        .where(ExperimentTraining.experiment_id == experiment_id)).all())

    def record(self, experiment_id: str, job_sha256: str, outcome: TrainingOutcome, artifact_root: Path) -> int:
        """Store one training's outcome in every pending row of that job; returns how many rows."""
        relative = relative_artifact_dir(outcome.artifact_dir, artifact_root) if outcome.artifact_dir else None
        with self.db.write() as session:
            result = session.execute(sa.update(ExperimentTraining).where(
                ExperimentTraining.experiment_id == experiment_id, ExperimentTraining.job_sha256 == job_sha256,
                ExperimentTraining.state == TrainingState.PENDING).values(
                candidate_id=outcome.candidate_id,
                state=TrainingState.SUCCEEDED if outcome.ok else TrainingState.FAILED, s=outcome.s,
                s_3d=outcome.s_3d, metrics=outcome.metrics, error=outcome.error, attempts=outcome.attempts,
                artifact_dir=relative or outcome.artifact_dir, finished_at=utcnow()))
            return result.rowcount or 0


class _Heartbeat:
    """Keeps a search's lease fresh while it runs (a thread; the engine may sit in a long training)."""

    def __init__(self, runs: RunStore, owner: str, run_id: str, every_s: float):
        self.runs, self.owner, self.run_id, self.every_s = runs, owner, run_id, every_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"d2c-heartbeat-{run_id}", daemon=True)

    def _loop(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                self.runs.heartbeat(self.owner, [self.run_id])
            except Exception:  # the database may be briefly unreachable; the next beat tries again
                pass

    def __enter__(self) -> _Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
