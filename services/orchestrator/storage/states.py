"""The life cycles of a run, a round and a candidate, and which moves between states are allowed.

Run:       queued ─► running ─► succeeded
             │          │ └───► failed ──────┐
             │          └─► cancelling ─► cancelled
             └──────────────────────────► cancelled ─► (resume) queued
           failed / cancelled ─► (resume) queued;  running ─► queued (its executor died: recovered)

Candidate: pending ─► training ─► succeeded | failed;  training ─► pending (its run stopped mid-training)

A round moves through the debate's phases in order and ends in `done`.
"""

from __future__ import annotations

from enum import StrEnum


class RunState(StrEnum):
    QUEUED = "queued"  # accepted, waiting for an executor slot
    RUNNING = "running"  # an executor advances it
    CANCELLING = "cancelling"  # cancel requested; stops at the next step boundary
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def terminal(self) -> bool:
        return self in TERMINAL_RUN_STATES

    @property
    def active(self) -> bool:
        return self in (RunState.RUNNING, RunState.CANCELLING)


TERMINAL_RUN_STATES = frozenset({RunState.SUCCEEDED, RunState.FAILED, RunState.CANCELLED})

RUN_TRANSITIONS: dict[RunState, frozenset[RunState]] = {
    RunState.QUEUED: frozenset({RunState.RUNNING, RunState.CANCELLED}),
    RunState.RUNNING: frozenset({RunState.SUCCEEDED, RunState.FAILED, RunState.CANCELLING, RunState.QUEUED}),
    RunState.CANCELLING: frozenset({RunState.CANCELLED, RunState.SUCCEEDED, RunState.FAILED}),
    RunState.SUCCEEDED: frozenset(),
    RunState.FAILED: frozenset({RunState.QUEUED}),
    RunState.CANCELLED: frozenset({RunState.QUEUED}),
}


class CandidateState(StrEnum):
    PENDING = "pending"  # its training job exists, no trainer has it yet
    TRAINING = "training"  # a trainer is working on it
    SUCCEEDED = "succeeded"  # trained and scored (S, S_3d, metrics)
    FAILED = "failed"  # rejected by the trainer, crashed or lost; `error` says which


CANDIDATE_TRANSITIONS: dict[CandidateState, frozenset[CandidateState]] = {
    CandidateState.PENDING: frozenset({CandidateState.TRAINING, CandidateState.SUCCEEDED, CandidateState.FAILED}),
    CandidateState.TRAINING: frozenset({CandidateState.PENDING, CandidateState.SUCCEEDED, CandidateState.FAILED}),
    CandidateState.SUCCEEDED: frozenset(),
    CandidateState.FAILED: frozenset(),
}


class RoundPhase(StrEnum):
    THESIS = "thesis"
    ANTITHESIS = "antithesis"
    SYNTHESIS = "synthesis"
    CRITIQUE = "critique"
    REWARD = "reward"
    TRAINING = "training"
    JUDGE = "judge"
    DONE = "done"


class TransitionError(ValueError):
    """A state change the life cycle does not allow (e.g. resuming a succeeded run)."""

    def __init__(self, kind: str, ident: str, current: str, wanted: str, allowed: frozenset):
        allowed_text = ", ".join(sorted(a.value for a in allowed)) or "none (it is final)"
        super().__init__(f"{kind} {ident!r} is {current}; it cannot become {wanted} (from {current}: {allowed_text})")
        self.kind, self.ident, self.current, self.wanted = kind, ident, current, wanted


def check_run_transition(run_id: str, current: RunState, wanted: RunState) -> None:
    if wanted not in RUN_TRANSITIONS[current]:
        raise TransitionError("run", run_id, current.value, wanted.value, RUN_TRANSITIONS[current])


def check_candidate_transition(candidate_id: str, current: CandidateState, wanted: CandidateState) -> None:
    if wanted is not current and wanted not in CANDIDATE_TRANSITIONS[current]:
        raise TransitionError("candidate", candidate_id, current.value, wanted.value, CANDIDATE_TRANSITIONS[current])
