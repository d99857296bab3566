"""The step-key grammar: how every stored step of a run is named, written and read back.

The engine stores each step's output under a key before it moves on (docs/architecture.md); the
database projection, the report loader and resume read the keys back. This module is the only place
that knows their shape:

    run/spec                  the RunSpec
    run/outcome               {best, candidates} once the run finished
    r{k}/thesis/{i}           a DesignProposal (also synthesis, bo)
    r{k}/antithesis/{i}       a Critique of thesis i (also critique: of the design the rewards are for)
    r{k}/reward/{i}/{j}       RewardProposal j for design i
    r{k}/train/{candidate}    a CandidateRecord with its training outcome
    r{k}/rung/{j}/{candidate} successive halving: the candidate's outcome at rung j (S at budget/eta^(R-j))
    r{k}/judge/{persona}      a JudgeCritique of round k's winner
    r{k}/round                the round's result as the engine decided it: {winner_id, best_s}
    r{k}/bo/ask               BO's proposed points of batch k
"""

from __future__ import annotations

import re
from dataclasses import dataclass

RUN_SPEC = "run/spec"
RUN_OUTCOME = "run/outcome"

DESIGN_PHASES = ("thesis", "synthesis", "bo")
CRITIQUE_PHASES = ("antithesis", "critique")

_KEY = re.compile(r"^r(?P<round>\d+)/(?P<kind>[a-z_]+)(?:/(?P<rest>.+))?$")
_INDEX = re.compile(r"^\d+$")
_PAIR = re.compile(r"^(\d+)/(\d+)$")
_NAME = re.compile(r"^[A-Za-z0-9._-]+$")
_RUNG = re.compile(r"^(\d+)/([A-Za-z0-9._-]+)$")


@dataclass(frozen=True)
class StepKey:
    """A parsed round step. `kind` is the phase name (thesis, synthesis, bo, antithesis, critique, reward,
    train, judge, round, bo_ask); the other fields are those the kind has."""

    round: int
    kind: str
    index: int | None = None  # design / critique index; the design index of a reward; a rung's index
    sample: int | None = None  # a reward's index among its design's programs
    name: str | None = None  # a candidate id (train) or a judge persona (judge)

    @property
    def phase(self) -> str:
        """The round phase the step belongs to (bo designs are proposals, bo_ask is BO's own)."""
        return {"train": "training", "rung": "training", "round": "judge", "bo_ask": "synthesis", "bo": "synthesis"}.get(self.kind,
                                                                                                    self.kind)


# ---- writing ---------------------------------------------------------------------------------------
def design(round_index: int, phase: str, index: int) -> str:
    if phase not in DESIGN_PHASES:
        raise ValueError(f"design phase {phase!r}: choose one of {', '.join(DESIGN_PHASES)}")
    return f"r{round_index}/{phase}/{index}"


def critique(round_index: int, phase: str, index: int) -> str:
    if phase not in CRITIQUE_PHASES:
        raise ValueError(f"critique phase {phase!r}: choose one of {', '.join(CRITIQUE_PHASES)}")
    return f"r{round_index}/{phase}/{index}"


def reward(round_index: int, design_index: int, sample: int) -> str:
    return f"r{round_index}/reward/{design_index}/{sample}"


def train(round_index: int, candidate_id: str) -> str:
    return f"r{round_index}/train/{_checked_name(candidate_id)}"


def rung(round_index: int, rung_index: int, candidate_id: str) -> str:
    return f"r{round_index}/rung/{rung_index}/{_checked_name(candidate_id)}"


def judge(round_index: int, persona: str) -> str:
    return f"r{round_index}/judge/{_checked_name(persona)}"


def round_result(round_index: int) -> str:
    return f"r{round_index}/round"


def bo_ask(round_index: int) -> str:
    return f"r{round_index}/bo/ask"


def _checked_name(name: str) -> str:
    if not _NAME.match(name):
        raise ValueError(f"step key name {name!r} must be letters, digits, '.', '_' or '-'")
    return name


# ---- reading ---------------------------------------------------------------------------------------
def parse(key: str) -> StepKey | None:
    """The StepKey of a round step, or None for run-level keys (run/spec, run/outcome) and unknown ones."""
    match = _KEY.match(key)
    if match is None:
        return None
    k, kind, rest = int(match.group("round")), match.group("kind"), match.group("rest")
    if kind in ("thesis", "synthesis", "antithesis", "critique") and rest and _INDEX.match(rest):
        return StepKey(k, kind, index=int(rest))
    if kind == "bo":
        if rest == "ask":
            return StepKey(k, "bo_ask")
        if rest and _INDEX.match(rest):
            return StepKey(k, "bo", index=int(rest))
        return None
    if kind == "reward" and rest and (pair := _PAIR.match(rest)):
        return StepKey(k, "reward", index=int(pair.group(1)), sample=int(pair.group(2)))
    if kind == "rung" and rest and (pair := _RUNG.match(rest)):
        return StepKey(k, "rung", index=int(pair.group(1)), name=pair.group(2))
    if kind in ("train", "judge") and rest and _NAME.match(rest):
        return StepKey(k, kind, name=rest)
    if kind == "round" and rest is None:
        return StepKey(k, "round")
    return None


def round_of(key: str) -> int | None:
    parsed = parse(key)
    return parsed.round if parsed is not None else None


def natural_order(key: str) -> list:
    """A sort key that puts r2/... before r10/... and thesis/2 before thesis/10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", key)]
