"""Reward-sandbox reports by (task, program sha256, dry run): the validation report a candidate shows,
and a memo so a program checked once (before a crash, or in another run) is not dry-run again."""

from __future__ import annotations

import sqlalchemy as sa

from services.orchestrator.storage.database import Database
from services.orchestrator.storage.tables import RewardCheck, utcnow
from services.orchestrator.storage.upsert import upsert
from shared.rewards.report import CheckReport


class RewardCheckStore:
    def __init__(self, db: Database):
        self.db = db

    def get(self, task: str, sha256: str, dry_run: bool) -> CheckReport | None:
        with self.db.read() as session:
            report = session.scalar(sa.select(RewardCheck.report).where(
                RewardCheck.task == task, RewardCheck.sha256 == sha256, RewardCheck.dry_run.is_(dry_run)))
        return None if report is None else CheckReport.model_validate(report)

    def latest(self, task: str, sha256: str) -> CheckReport | None:
        """The most thorough report there is: with the dry run if one was made."""
        return self.get(task, sha256, True) or self.get(task, sha256, False)

    def put(self, report: CheckReport, dry_run: bool) -> None:
        with self.db.write() as session:
            upsert(session, RewardCheck, {"task": report.task, "sha256": report.sha256, "dry_run": dry_run,
                                          "ok": report.ok, "report": report.model_dump(mode="json"),
                                          "created_at": utcnow()},
                   keys=("task", "sha256", "dry_run"), update=("ok", "report"))
