"""Why a candidate was not trained."""

from __future__ import annotations

from typing import Literal

RejectedPart = Literal["task", "design", "reward", "hyperparameters"]


class CandidateRejected(ValueError):
    """The job's input is unusable (invalid design, rejected reward, impossible budget): nothing was trained.

    Deterministic: retrying the same job gives the same answer, so pools never retry it.
    """

    def __init__(self, part: RejectedPart, message: str, issues: list[dict] | None = None):
        super().__init__(message)
        self.part: RejectedPart = part
        self.message = message
        self.issues = issues or []
