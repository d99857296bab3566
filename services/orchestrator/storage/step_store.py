"""The engine's StepStore on the orchestrator database (its source of truth).

`put` stores the step and projects it into the normalized tables in one transaction, committed
before it returns: the engine moves on only once its step is durable.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import sqlalchemy as sa

from services.orchestrator.storage.database import Database
from services.orchestrator.storage.projection import Projector
from services.orchestrator.storage.runs import add_event, touch
from services.orchestrator.storage.tables import EngineStep, utcnow
from services.orchestrator.storage.upsert import upsert


class DatabaseStepStore:
    def __init__(self, db: Database, artifact_root: str | Path):
        self.db = db
        self.projector = Projector(Path(artifact_root))

    def get(self, run_id: str, key: str) -> dict | None:
        with self.db.read() as session:
            raw = session.scalar(sa.select(EngineStep.payload).where(EngineStep.run_id == run_id,
                                                                     EngineStep.key == key))
        return None if raw is None else json.loads(raw)

    def put(self, run_id: str, key: str, payload: dict) -> None:
        text = json.dumps(payload, allow_nan=False)
        with self.db.write() as session:
            upsert(session, EngineStep, {"run_id": run_id, "key": key, "payload": text, "created_at": utcnow()},
                   keys=("run_id", "key"), update=("payload",))
            kind = self.projector.project(session, run_id, key, payload)
            if kind == "train":
                add_event(session, run_id, "candidate", {"candidate_id": payload.get("candidate_id"),
                                                         "state": payload.get("state"), "s": payload.get("s")})
            touch(session, run_id)

    def keys(self, run_id: str) -> Iterable[str]:
        with self.db.read() as session:
            return list(session.scalars(sa.select(EngineStep.key).where(EngineStep.run_id == run_id)
                                        .order_by(EngineStep.key)))
