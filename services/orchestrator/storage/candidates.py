"""Candidates before their result: the trainer adapter registers each job (pending) and marks it
training when a trainer takes it. The result itself arrives through the step store's projection."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import sqlalchemy as sa

from services.orchestrator.engine.steps import candidate_slot
from services.orchestrator.storage.database import Database
from services.orchestrator.storage.projection import relative_artifact_dir
from services.orchestrator.storage.runs import add_event, touch
from services.orchestrator.storage.states import CandidateState, check_candidate_transition
from services.orchestrator.storage.tables import Candidate, utcnow
from services.orchestrator.storage.upsert import upsert
from services.trainer_worker.job import TrainingJob


class CandidateStore:
    def __init__(self, db: Database, artifact_root: str | Path):
        self.db = db
        self.artifact_root = Path(artifact_root)

    def register(self, run_id: str, jobs: Sequence[TrainingJob], round_index: int) -> None:
        """A row per job, pending, unless the candidate is already known (then it is left as it is)."""
        now = utcnow()
        with self.db.write() as session:
            for job in jobs:
                k, i, j = candidate_slot(job.candidate_id, round_index)
                sha = hashlib.sha256(job.reward_source.encode()).hexdigest() if job.reward_source else None
                upsert(session, Candidate, {
                    "id": job.candidate_id, "run_id": run_id, "round": k, "design_index": i, "reward_index": j,
                    "state": CandidateState.PENDING, "params": list(job.params or []), "rationale": "",
                    "reward_source": job.reward_source, "reward_sha256": sha, "critique": "", "metrics": {},
                    "attempts": 0, "artifact_dir": relative_artifact_dir(job.artifact_dir, self.artifact_root),
                    "created_at": now}, keys=("id",), update=())
            add_event(session, run_id, "training", {"round": round_index, "candidates": [j.candidate_id for j in jobs]})
            touch(session, run_id)

    def mark_training(self, run_id: str, candidate_id: str, worker: str) -> None:
        with self.db.write() as session:
            row = session.get(Candidate, candidate_id)
            if row is None or row.state is not CandidateState.PENDING:
                return  # finished already (replayed) or unknown: nothing to mark
            check_candidate_transition(candidate_id, row.state, CandidateState.TRAINING)
            row.state = CandidateState.TRAINING
            row.started_at = utcnow()
            row.worker = worker[:64]
            add_event(session, run_id, "dispatch", {"candidate_id": candidate_id, "worker": worker})
            touch(session, run_id)

    def curve_point(self, run_id: str, candidate_id: str, point: dict) -> None:
        """A training candidate's learning-curve point (segmented training, after each segment), as a `curve`
        event of the run's stream: {candidate_id, steps, total_steps, eval_reward, s}."""
        with self.db.write() as session:
            add_event(session, run_id, "curve", {"candidate_id": candidate_id, **point})
            touch(session, run_id)

    def states(self, run_id: str) -> dict[str, CandidateState]:
        with self.db.read() as session:
            rows = session.execute(sa.select(Candidate.id, Candidate.state).where(Candidate.run_id == run_id)).all()
        return {r.id: r.state for r in rows}
