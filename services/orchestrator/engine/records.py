"""What a run produces, step by step: proposals, critiques, reward programs, candidates, judges.

Every record is a pydantic model so the step store can persist it as JSON and replay it on resume.
"""

from __future__ import annotations

from enum import StrEnum

from pydantic import BaseModel, Field

from shared.stability import is_stability_issue


class DesignProposal(BaseModel):
    """A design from the design agent (thesis or synthesis), after validation and repair."""

    phase: str
    index: int
    params: list[float] | None  # None when every attempt failed validation (dropped)
    description: str = ""
    attempts: int = 1
    errors: list[str] = Field(default_factory=list)  # the validator's complaints, per failed attempt
    source: str = ""  # the model that answered ('offline' for the offline agents)

    @property
    def valid(self) -> bool:
        return self.params is not None


class Critique(BaseModel):
    """The control agent's one-sentence critique of a design (antithesis)."""

    index: int
    text: str


class RewardProposal(BaseModel):
    design_index: int
    index: int
    source_code: str | None  # None when every attempt failed the checks (dropped)
    attempts: int = 1
    first_attempt_ok: bool = False
    errors: list[str] = Field(default_factory=list)
    model: str = ""


class CandidateState(StrEnum):
    PENDING = "pending"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


class CandidateRecord(BaseModel):
    """One trained (design, reward) pair: the unit the archive ranks by S."""

    candidate_id: str
    round: int
    design_index: int
    reward_index: int
    params: list[float]
    rationale: str = ""
    reward_source: str | None = None  # None: the task's stock reward
    critique: str = ""
    state: CandidateState = CandidateState.PENDING
    s: float | None = None
    s_3d: float | None = None
    metrics: dict[str, float] = Field(default_factory=dict)
    error: str | None = None
    attempts: int = 0
    artifact_dir: str | None = None
    worker: str | None = None  # the trainer that trained it
    program_call: str | None = None  # the compiled-program call it trained in
    # Set when the design or the reward is the engine's fallback, not an agent's answer (docs/architecture.md,
    # "Fallbacks"): what was replaced and why.
    fallback: str | None = None
    # Successive halving (RunSpec.schedule): env steps trained, the rung a stopped candidate stopped at (None:
    # trained to the full budget) and its S there. A stopped candidate has no `s`: rankings see full-budget S only.
    env_steps: int | None = None
    stopped_rung: int | None = None
    s_rung: float | None = None
    # The physics profile it was trained under (the run's; older records predate the field).
    physics: str = "reference"

    @property
    def score(self) -> float:
        """S for ranking; failed candidates rank below every trained one."""
        return self.s if self.s is not None else float("-inf")


class JudgeCritique(BaseModel):
    persona: str
    observation: str | None


class RoundRecord(BaseModel):
    round: int
    theses: list[DesignProposal] = Field(default_factory=list)
    critiques: list[Critique] = Field(default_factory=list)
    syntheses: list[DesignProposal] = Field(default_factory=list)
    rewards: list[RewardProposal] = Field(default_factory=list)
    candidates: list[CandidateRecord] = Field(default_factory=list)
    winner_id: str | None = None
    judges: list[JudgeCritique] = Field(default_factory=list)
    notes: list[str] = Field(default_factory=list)


class ReliabilityStats(BaseModel):
    """The paper's reliability numbers (first-attempt compile, repair success, discards)."""

    reward_programs: int = 0
    reward_first_attempt_ok: int = 0
    reward_repaired: int = 0
    reward_discarded: int = 0
    design_proposals: int = 0
    design_first_attempt_ok: int = 0
    design_discarded: int = 0
    # Proposals with an attempt refused by the physics stability screen (shared.stability), repaired or not.
    design_unstable: int = 0
    candidates: int = 0
    candidates_failed: int = 0
    design_fallbacks: int = 0  # rounds whose every design was invalid: the archive's best or stock design stood in
    reward_fallbacks: int = 0  # designs whose every program was discarded: the stock reward stood in

    def count_design(self, p: DesignProposal) -> None:
        self.design_proposals += 1
        self.design_first_attempt_ok += int(p.valid and p.attempts == 1)
        self.design_discarded += int(not p.valid)
        self.design_unstable += int(any(is_stability_issue(e) for e in p.errors))

    def count_reward(self, r: RewardProposal) -> None:
        self.reward_programs += 1
        self.reward_first_attempt_ok += int(r.first_attempt_ok)
        self.reward_repaired += int(r.source_code is not None and not r.first_attempt_ok)
        self.reward_discarded += int(r.source_code is None)

    def count_candidate(self, c: CandidateRecord) -> None:
        self.candidates += 1
        self.candidates_failed += int(c.state is CandidateState.FAILED)

    def rates(self) -> dict[str, float | None]:
        def ratio(a: int, b: int) -> float | None:
            return a / b if b else None

        failed_first = self.reward_programs - self.reward_first_attempt_ok
        return {
            "reward_first_attempt_compile_rate": ratio(self.reward_first_attempt_ok, self.reward_programs),
            "reward_repair_success_rate": ratio(self.reward_repaired, failed_first),
            "design_rejection_rate": ratio(self.design_proposals - self.design_first_attempt_ok,
                                           self.design_proposals),
            "candidate_discard_rate": ratio(self.reward_discarded + self.design_discarded,
                                            self.candidates + self.reward_discarded + self.design_discarded),
        }
