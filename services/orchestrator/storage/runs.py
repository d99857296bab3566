"""Runs and their life cycle in the database: create, list, transitions, executor leases, events.

Every method is one transaction, committed before it returns: the executor persists a transition
before it acts on it. Every change to a run bumps its `version` (the API's ETag).
"""

from __future__ import annotations

import secrets
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta

import sqlalchemy as sa
from sqlalchemy.orm import Session

from services.orchestrator.engine.spec import RunSpec
from services.orchestrator.storage.database import Database
from services.orchestrator.storage.states import (
    CandidateState,
    RoundPhase,
    RunState,
    check_run_transition,
)
from services.orchestrator.storage.tables import Candidate, Event, Round, Run, utcnow
from services.orchestrator.storage.upsert import upsert


class RunNotFound(LookupError):
    def __init__(self, run_id: str):
        super().__init__(f"no run with id {run_id!r}")
        self.run_id = run_id


def new_run_id() -> str:
    return f"run-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{secrets.token_hex(3)}"


def touch(session: Session, run_id: str) -> None:
    """Bump the run's version (its ETag) and updated_at."""
    session.execute(sa.update(Run).where(Run.id == run_id)
                    .values(version=Run.version + 1, updated_at=utcnow()))


def add_event(session: Session, run_id: str, kind: str, data: dict | None = None) -> None:
    session.add(Event(run_id=run_id, kind=kind, data=data or {}, created_at=utcnow()))


@dataclass(frozen=True)
class RunPage:
    runs: list[Run]
    total: int


class RunStore:
    def __init__(self, db: Database):
        self.db = db

    # ---- create and read -----------------------------------------------------------------------
    def create(self, spec: RunSpec, candidate_budget: int, run_id: str | None = None,
               events: Sequence[tuple[str, dict]] = ()) -> Run:
        """A queued run; `events` (kind, data) are stored with it, in the same transaction (an executor that
        claims the run at once already finds them)."""
        run_id = run_id or new_run_id()
        now = utcnow()
        run = Run(id=run_id, state=RunState.QUEUED, task=spec.task, method=spec.method.value, rounds=spec.rounds,
                  designs=spec.designs, rewards=spec.rewards, budget=spec.budget, llm=spec.llm, seed=spec.seed,
                  spec=spec.model_dump(mode="json"), candidate_budget=candidate_budget, candidates_done=0,
                  candidates_failed=0, cancel_requested=False, executions=0, version=1, created_at=now,
                  updated_at=now)
        with self.db.write() as session:
            session.add(run)
            session.flush()
            add_event(session, run_id, "state", {"state": RunState.QUEUED.value})
            for kind, data in events:
                add_event(session, run_id, kind, data)
        return run

    def get(self, run_id: str) -> Run:
        with self.db.read() as session:
            run = session.get(Run, run_id)
        if run is None:
            raise RunNotFound(run_id)
        return run

    def version(self, run_id: str) -> int:
        with self.db.read() as session:
            version = session.scalar(sa.select(Run.version).where(Run.id == run_id))
        if version is None:
            raise RunNotFound(run_id)
        return version

    def list(self, *, states: Sequence[RunState] = (), task: str | None = None, method: str | None = None,
             limit: int = 50, offset: int = 0) -> RunPage:
        query = sa.select(Run)
        if states:
            query = query.where(Run.state.in_(list(states)))
        if task:
            query = query.where(Run.task == task)
        if method:
            query = query.where(Run.method == method)
        with self.db.read() as session:
            total = session.scalar(sa.select(sa.func.count()).select_from(query.subquery())) or 0
            runs = list(session.scalars(query.order_by(Run.created_at.desc(), Run.id.desc())
                                        .limit(limit).offset(offset)))
        return RunPage(runs=runs, total=total)

    def spec(self, run_id: str) -> RunSpec:
        return RunSpec.model_validate(self.get(run_id).spec)

    def cancel_requested(self, run_id: str) -> bool:
        with self.db.read() as session:
            flag = session.scalar(sa.select(Run.cancel_requested).where(Run.id == run_id))
        if flag is None:
            raise RunNotFound(run_id)
        return bool(flag)

    # ---- transitions ---------------------------------------------------------------------------
    def _locked(self, session: Session, run_id: str) -> Run:
        run = session.scalars(sa.select(Run).where(Run.id == run_id).with_for_update()).one_or_none()
        if run is None:
            raise RunNotFound(run_id)
        return run

    def _move(self, session: Session, run: Run, wanted: RunState, **event: object) -> None:
        check_run_transition(run.id, run.state, wanted)
        previous = run.state
        now = utcnow()
        run.state = wanted
        run.updated_at = now
        run.version += 1
        if wanted is RunState.RUNNING and run.started_at is None:
            run.started_at = now
        if wanted.terminal:
            run.finished_at = now
            run.owner = None
            run.heartbeat_at = None
        add_event(session, run.id, "state", {"state": wanted.value, "from": previous.value, **event})

    def request_cancel(self, run_id: str) -> Run:
        """Queued: cancelled at once. Running: cancelling (the executor stops at the next step)."""
        with self.db.write() as session:
            run = self._locked(session, run_id)
            if run.state is RunState.QUEUED:
                self._move(session, run, RunState.CANCELLED, reason="cancelled before it started")
            elif run.state is RunState.RUNNING:
                run.cancel_requested = True
                self._move(session, run, RunState.CANCELLING)
            elif run.state is not RunState.CANCELLING:
                check_run_transition(run_id, run.state, RunState.CANCELLED)
        return self.get(run_id)

    def resume(self, run_id: str) -> Run:
        """A failed or cancelled run goes back to the queue; the engine replays what is stored."""
        with self.db.write() as session:
            run = self._locked(session, run_id)
            self._move(session, run, RunState.QUEUED, reason="resumed")
            run.cancel_requested = False
            run.error = None
            run.finished_at = None
        return self.get(run_id)

    def claim(self, owner: str, limit: int, *, only: str | None = None) -> list[str]:
        """Take up to `limit` queued runs (oldest first; `only`: that run alone) for executor `owner`; safe
        across processes."""
        claimed: list[str] = []
        if limit <= 0:
            return claimed
        query = sa.select(Run.id).where(Run.state == RunState.QUEUED)
        if only is not None:
            query = query.where(Run.id == only)
        with self.db.write() as session:
            candidates = list(session.scalars(query.order_by(Run.created_at, Run.id).limit(limit)))
            now = utcnow()
            for run_id in candidates:
                result = session.execute(
                    sa.update(Run).where(Run.id == run_id, Run.state == RunState.QUEUED)
                    .values(state=RunState.RUNNING, owner=owner, heartbeat_at=now, executions=Run.executions + 1,
                            started_at=sa.func.coalesce(Run.started_at, now), updated_at=now,
                            version=Run.version + 1))
                if result.rowcount == 1:
                    add_event(session, run_id, "state", {"state": RunState.RUNNING.value,
                                                         "from": RunState.QUEUED.value, "executor": owner})
                    claimed.append(run_id)
        return claimed

    def finish(self, run_id: str, owner: str, wanted: RunState, error: str | None = None) -> bool:
        """The executor's last word on a run it owns: succeeded, failed, cancelled, or queued (shutdown)."""
        with self.db.write() as session:
            run = self._locked(session, run_id)
            if run.owner != owner or not run.state.active:
                return False  # another executor recovered it meanwhile; its word counts
            if wanted is RunState.CANCELLED and run.state is RunState.RUNNING:
                run.cancel_requested = True
                self._move(session, run, RunState.CANCELLING)
            if wanted is RunState.QUEUED and run.state is RunState.CANCELLING:
                wanted = RunState.CANCELLED
            self._move(session, run, wanted, **({"error": error} if error else {}))
            run.error = error
            if wanted is RunState.QUEUED:
                run.owner = None
                run.heartbeat_at = None
            _requeue_training(session, run_id)
        return True

    def heartbeat(self, owner: str, run_ids: Iterable[str]) -> None:
        ids = list(run_ids)
        if not ids:
            return
        with self.db.write() as session:
            session.execute(sa.update(Run).where(Run.id.in_(ids), Run.owner == owner).values(heartbeat_at=utcnow()))

    def recover(self, is_orphan: Callable[[str | None, datetime | None], bool]) -> list[str]:
        """Runs whose executor is gone: running ones go back to the queue, cancelling ones are cancelled."""
        recovered = []
        with self.db.write() as session:
            active = list(session.scalars(sa.select(Run).where(Run.state.in_([RunState.RUNNING,
                                                                                  RunState.CANCELLING]))
                                          .with_for_update()))
            for run in active:
                if not is_orphan(run.owner, run.heartbeat_at):
                    continue
                previous_owner = run.owner
                wanted = RunState.QUEUED if run.state is RunState.RUNNING else RunState.CANCELLED
                self._move(session, run, wanted, reason="its executor stopped", executor=previous_owner)
                run.owner = None
                run.heartbeat_at = None
                _requeue_training(session, run.id)
                recovered.append(run.id)
        return recovered

    def stale_before(self, lease_s: float) -> datetime:
        return utcnow() - timedelta(seconds=lease_s)

    # ---- progress ------------------------------------------------------------------------------
    def set_phase(self, run_id: str, round_index: int, phase: RoundPhase) -> None:
        """Where the run is now; opens the round's row and closes the earlier rounds."""
        with self.db.write() as session:
            run = session.get(Run, run_id)
            if run is None:
                raise RunNotFound(run_id)
            if run.current_round == round_index and run.current_phase == phase.value:
                return
            now = utcnow()
            ensure_round(session, run_id, round_index, phase)
            session.execute(sa.update(Round).where(Round.run_id == run_id, Round.round == round_index)
                            .values(phase=phase))
            session.execute(sa.update(Round).where(Round.run_id == run_id, Round.round < round_index,
                                                   Round.finished_at.is_(None))
                            .values(phase=RoundPhase.DONE, finished_at=now))
            run.current_round = round_index
            run.current_phase = phase.value
            run.version += 1
            run.updated_at = now
            add_event(session, run_id, "phase", {"round": round_index, "phase": phase.value})

    def close_rounds(self, run_id: str) -> None:
        with self.db.write() as session:
            session.execute(sa.update(Round).where(Round.run_id == run_id, Round.finished_at.is_(None))
                            .values(phase=RoundPhase.DONE, finished_at=utcnow()))
            session.execute(sa.update(Run).where(Run.id == run_id).values(current_phase=RoundPhase.DONE.value))
            touch(session, run_id)

    def event(self, run_id: str, kind: str, data: dict) -> None:
        with self.db.write() as session:
            add_event(session, run_id, kind, data)
            touch(session, run_id)

    def events(self, run_id: str, after: int = 0, limit: int = 200) -> list[Event]:
        with self.db.read() as session:
            return list(session.scalars(sa.select(Event).where(Event.run_id == run_id, Event.id > after)
                                        .order_by(Event.id).limit(limit)))


def ensure_round(session: Session, run_id: str, round_index: int, phase: RoundPhase) -> None:
    upsert(session, Round, {"run_id": run_id, "round": round_index, "phase": phase, "started_at": utcnow()},
           keys=("run_id", "round"), update=())


def _requeue_training(session: Session, run_id: str) -> None:
    """Candidates a stopped run left in a trainer go back to pending (their training did not finish)."""
    session.execute(sa.update(Candidate).where(Candidate.run_id == run_id, Candidate.state == CandidateState.TRAINING)
                    .values(state=CandidateState.PENDING, started_at=None))
