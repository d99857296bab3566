"""The debate engine: runs a method (engine/methods/) over the round steps (engine/steps.py) and the
engine's ports (engine/ports.py).

Every step — each design proposal, critique, reward program, training result and judge critique —
is written to the step store under its key (engine/step_keys.py) before the engine moves on, and
read back instead of recomputed when the run is resumed. Selection uses the simulator score S
alone (engine/archive.py); the judges only write text for the next round.

Nothing here does I/O of its own: the service, `d2c run`, experiments and the report loader all
get their Engine from services/orchestrator/wiring.py, with real or replaying ports.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pydantic import BaseModel

from services.orchestrator.engine import step_keys
from services.orchestrator.engine.agents import RequestFactory
from services.orchestrator.engine.methods import strategy
from services.orchestrator.engine.ports import LLMPort, RewardCheckPort, StepStore, TrainerPort
from services.orchestrator.engine.records import CandidateRecord, ReliabilityStats, RoundRecord
from services.orchestrator.engine.spec import Method, RunSpec
from services.orchestrator.engine.steps import Progress, RoundSteps, RunCancelled, RunState
from shared.tasks import get_task

__all__ = ["Engine", "RunCancelled", "RunOutcome", "candidate_budget"]


class RunOutcome(BaseModel):
    run_id: str
    spec: RunSpec
    rounds: list[RoundRecord]
    archive: list[CandidateRecord]
    best: CandidateRecord | None
    best_per_round: dict[int, float]
    reliability: ReliabilityStats
    candidate_budget: int


def candidate_budget(spec: RunSpec) -> int:
    """Trained candidates a method is allowed (the paper's Table of candidate budgets)."""
    if spec.method is Method.DEFAULT:
        return 1
    if spec.method is Method.ROBOMORE:
        from services.orchestrator.engine.methods.robomore import COARSE_DESIGNS, COARSE_REWARDS

        return COARSE_DESIGNS * COARSE_REWARDS
    return spec.rounds * spec.designs * spec.rewards


class Engine:
    def __init__(self, llm: LLMPort, trainer: TrainerPort, reward_checks: RewardCheckPort | None, store: StepStore,
                 artifact_root: str | Path, progress: Progress | None = None,
                 should_stop: Callable[[], bool] | None = None):
        self.llm = llm
        self.trainer = trainer
        self.reward_checks = reward_checks
        self.store = store
        self.artifact_root = Path(artifact_root)
        self.progress = progress or (lambda event, data: None)
        self.should_stop = should_stop

    def steps_for(self, spec: RunSpec, run_id: str) -> RoundSteps:
        """The round steps of run `run_id` (fresh state: a run rebuilds its archive by replaying its steps)."""
        task = get_task(spec.task)
        validator = (lambda source: self.reward_checks.check(spec.task, source)) if self.reward_checks else None
        factory = RequestFactory(task, run_id, spec.seed, spec.llm, spec.design_repairs, spec.reward_repairs,
                                 reward_validator=validator, physics=spec.physics)
        return RoundSteps(RunState(spec=spec, run_id=run_id), factory, self.llm, self.trainer, self.store,
                          self.artifact_root, self.progress, self.should_stop)

    def run(self, spec: RunSpec, run_id: str) -> RunOutcome:
        stored = self.store.get(run_id, step_keys.RUN_SPEC)
        if stored is not None and RunSpec.model_validate(stored) != spec:
            raise ValueError(f"run {run_id!r} was started with another specification: {stored}")
        self.store.put(run_id, step_keys.RUN_SPEC, spec.model_dump(mode="json"))
        steps = self.steps_for(spec, run_id)
        strategy(spec.method)(steps)
        state = steps.state
        best = state.archive.best()
        outcome = RunOutcome(run_id=run_id, spec=spec, rounds=state.rounds, archive=state.archive.entries, best=best,
                             best_per_round=state.archive.best_per_round(), reliability=state.stats,
                             candidate_budget=candidate_budget(spec))
        self.store.put(run_id, step_keys.RUN_OUTCOME, {"best": best.candidate_id if best else None,
                                                       "candidates": len(state.archive.entries)})
        self.progress("run_done", {"run_id": run_id, "best": best.s if best else None})
        return outcome
