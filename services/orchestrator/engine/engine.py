"""The debate engine: Algorithm 1 of the paper and its ablations, over the engine's ports.

Every step — each design proposal, critique, reward program, training result and judge
critique — is written to the step store under a key (round/phase/index) before the engine moves
on, and read back instead of recomputed when the run is resumed. Selection uses the simulator
score S alone; the judges only write text for the next round.
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import BaseModel

from services.llm_gateway import LLMRequest, LLMResult
from services.orchestrator.engine.agents import RequestFactory
from services.orchestrator.engine.archive import Archive
from services.orchestrator.engine.ports import (
    LLMPort,
    RewardCheckPort,
    StepStore,
    TrainerPort,
    TrainingOutcome,
)
from services.orchestrator.engine.prompt_templates import judge_personas
from services.orchestrator.engine.records import (
    CandidateRecord,
    CandidateState,
    Critique,
    DesignProposal,
    JudgeCritique,
    ReliabilityStats,
    RewardProposal,
    RoundRecord,
)
from services.orchestrator.engine.spec import Method, RunSpec
from services.trainer_worker.hyperparams import Budget
from services.trainer_worker.job import TrainingJob
from shared.design_features import design_features
from shared.tasks import get_task

Progress = Callable[[str, dict], None]


class RunCancelled(Exception):
    """Raised between steps when the engine's `should_stop` hook says so; every finished step is stored."""

    def __init__(self, run_id: str, where: str):
        super().__init__(f"run {run_id!r} stopped before {where}")
        self.run_id = run_id
        self.where = where

# Methods built on the thesis–antithesis–synthesis round, and how each differs.
_D2C_FAMILY = {Method.D2C, Method.NO_JUDGES, Method.THESIS_ONLY, Method.ZERO_SHOT}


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
        return 125
    return spec.rounds * spec.designs * spec.rewards


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "-", text)


@dataclass
class _RunState:
    spec: RunSpec
    run_id: str
    archive: Archive = field(default_factory=Archive)
    rounds: list[RoundRecord] = field(default_factory=list)
    stats: ReliabilityStats = field(default_factory=ReliabilityStats)
    judges: list[tuple[str, str | None]] = field(default_factory=list)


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

    def _check_stop(self, run_id: str, where: str) -> None:
        """The cancellation hook: checked between steps, never inside one."""
        if self.should_stop is not None and self.should_stop():
            raise RunCancelled(run_id, where)

    # ---- entry point -------------------------------------------------------------------------
    def run(self, spec: RunSpec, run_id: str) -> RunOutcome:
        stored = self.store.get(run_id, "run/spec")
        if stored is not None and RunSpec.model_validate(stored) != spec:
            raise ValueError(f"run {run_id!r} was started with another specification: {stored}")
        self.store.put(run_id, "run/spec", spec.model_dump(mode="json"))
        task = get_task(spec.task)
        validator = (lambda source: self.reward_checks.check(spec.task, source)) if self.reward_checks else None
        factory = RequestFactory(task, run_id, spec.seed, spec.llm, spec.design_repairs, spec.reward_repairs,
                                 reward_validator=validator)
        state = _RunState(spec=spec, run_id=run_id)
        if spec.method is Method.DEFAULT:
            self._default_round(state)
        elif spec.method in _D2C_FAMILY:
            for k in range(1, spec.rounds + 1):
                self._check_stop(run_id, f"round {k}")
                self._debate_round(state, factory, k)
        elif spec.method is Method.SINGLE_AGENT:
            for k in range(1, spec.rounds + 1):
                self._check_stop(run_id, f"round {k}")
                self._single_agent_round(state, factory, k)
        else:
            from services.orchestrator.engine import baselines

            baselines.run(self, state, factory)
        best = state.archive.best()
        outcome = RunOutcome(run_id=run_id, spec=spec, rounds=state.rounds, archive=state.archive.entries, best=best,
                             best_per_round=state.archive.best_per_round(), reliability=state.stats,
                             candidate_budget=candidate_budget(spec))
        self.store.put(run_id, "run/outcome", {"best": best.candidate_id if best else None,
                                               "candidates": len(state.archive.entries)})
        self.progress("run_done", {"run_id": run_id, "best": best.s if best else None})
        return outcome

    # ---- memoised LLM phases -----------------------------------------------------------------
    @staticmethod
    def _decode_design(phase: str, index: int) -> Callable[[LLMRequest, LLMResult], DesignProposal]:
        def decode(request: LLMRequest, result: LLMResult) -> DesignProposal:
            errors = [e for a in result.attempts for e in a.errors]
            value = result.value if result.ok else None
            return DesignProposal(phase=phase, index=index, params=list(value.parameters) if value else None,
                                  description=value.description if value else "", attempts=len(result.attempts),
                                  errors=errors, source=result.model or "")

        return decode

    def _designs(self, state: _RunState, k: int, phase: str, requests: list[tuple[int, LLMRequest]]
                 ) -> list[DesignProposal]:
        keyed = [(f"r{k}/{phase}/{i}", r) for i, r in requests]
        results = self._ask_batch(state.run_id, keyed, lambda key: self._decode_design(phase, int(key.split("/")[-1])),
                                  DesignProposal)
        for p in results:
            state.stats.design_proposals += 1
            state.stats.design_first_attempt_ok += int(p.valid and p.attempts == 1)
            state.stats.design_discarded += int(not p.valid)
            self.progress("design", {"round": k, "phase": phase, "index": p.index, "valid": p.valid})
        return results  # type: ignore[return-value]

    def _ask_batch(self, run_id: str, keyed: Sequence[tuple[str, LLMRequest]],
                   decoder_for: Callable[[str], Callable[[LLMRequest, LLMResult], BaseModel]],
                   model: type[BaseModel]) -> list[BaseModel]:
        """Answer each (key, request): from the store when done before, else the LLM, all at once."""
        out: dict[str, BaseModel] = {}
        todo = []
        for key, request in keyed:
            stored = self.store.get(run_id, key)
            if stored is not None:
                out[key] = model.model_validate(stored)
            else:
                todo.append((key, request))
        if todo:
            self._check_stop(run_id, todo[0][0])
            results = self.llm.complete_many([r for _, r in todo])
            for (key, request), result in zip(todo, results, strict=True):
                record = decoder_for(key)(request, result)
                self.store.put(run_id, key, record.model_dump(mode="json"))
                out[key] = record
        return [out[key] for key, _ in keyed]

    def _critiques(self, state: _RunState, factory: RequestFactory, k: int, phase: str,
                   designs: list[DesignProposal]) -> dict[int, Critique]:
        task = factory.task
        reference = design_features(task, task.design_space.default).as_context()
        keyed = []
        for d in designs:
            if d.valid:
                physics = design_features(task, d.params).as_context()
                keyed.append((f"r{k}/{phase}/{d.index}", factory.critique(k, d.index, phase, d.params, physics,
                                                                          reference)))

        def decoder_for(key: str):
            index = int(key.split("/")[-1])
            return lambda request, result: Critique(index=index, text=str(result.value) if result.ok else "")

        critiques = self._ask_batch(state.run_id, keyed, decoder_for, Critique)
        return {c.index: c for c in critiques}  # type: ignore[attr-defined]

    def _rewards(self, state: _RunState, factory: RequestFactory, k: int, designs: list[DesignProposal],
                 critiques: dict[int, Critique], feedback: str | None, role: str = "reward") -> list[RewardProposal]:
        keyed = []
        for d in designs:
            if not d.valid:
                continue
            critique = critiques[d.index].text if d.index in critiques else ""
            for j in range(state.spec.rewards):
                keyed.append((f"r{k}/reward/{d.index}/{j}",
                              factory.reward(k, d.index, j, d.params, critique, feedback, role=role)))

        def decoder_for(key: str):
            _, _, i, j = key.split("/")

            def decode(request: LLMRequest, result: LLMResult) -> RewardProposal:
                errors = [e for a in result.attempts for e in a.errors]
                first_ok = bool(result.attempts) and not result.attempts[0].errors
                return RewardProposal(design_index=int(i), index=int(j), source_code=result.value if result.ok else None,
                                      attempts=len(result.attempts), first_attempt_ok=first_ok, errors=errors,
                                      model=result.model or "")

            return decode

        rewards = self._ask_batch(state.run_id, keyed, decoder_for, RewardProposal)
        for r in rewards:
            state.stats.reward_programs += 1
            state.stats.reward_first_attempt_ok += int(r.first_attempt_ok)
            state.stats.reward_repaired += int(r.source_code is not None and not r.first_attempt_ok)
            state.stats.reward_discarded += int(r.source_code is None)
        return rewards  # type: ignore[return-value]

    # ---- training ----------------------------------------------------------------------------
    def _train(self, state: _RunState, k: int, candidates: list[CandidateRecord]) -> list[CandidateRecord]:
        """Train the round's candidates that have no stored result; store each as it finishes."""
        done: dict[str, CandidateRecord] = {}
        jobs = []
        for c in candidates:
            stored = self.store.get(state.run_id, f"r{k}/train/{c.candidate_id}")
            if stored is not None:
                done[c.candidate_id] = CandidateRecord.model_validate(stored)
                continue
            jobs.append(TrainingJob(candidate_id=c.candidate_id, task=state.spec.task, params=c.params,
                                    reward_source=c.reward_source, budget=Budget(profile=state.spec.budget),
                                    seed=self._candidate_seed(state.spec.seed, k, c.design_index, c.reward_index),
                                    artifact_dir=str(self.artifact_root / _safe(state.run_id) / c.candidate_id)))
        by_id = {c.candidate_id: c for c in candidates}
        if jobs:
            self._check_stop(state.run_id, f"r{k}/train")
            self.progress("training", {"round": k, "candidates": len(jobs)})
            for outcome in self.trainer.train(jobs):
                record = self._with_outcome(by_id[outcome.candidate_id], outcome)
                self.store.put(state.run_id, f"r{k}/train/{record.candidate_id}", record.model_dump(mode="json"))
                done[record.candidate_id] = record
                self.progress("candidate", {"round": k, "candidate_id": record.candidate_id, "s": record.s,
                                            "state": record.state.value})
                if len(done) < len(candidates):
                    self._check_stop(state.run_id, f"r{k}/train (after {record.candidate_id})")
        missing = [c.candidate_id for c in candidates if c.candidate_id not in done]
        for cid in missing:  # a pool that lost a job must say so; never drop a candidate silently
            record = by_id[cid].model_copy(update={"state": CandidateState.FAILED,
                                                   "error": "the trainer pool returned no result"})
            self.store.put(state.run_id, f"r{k}/train/{cid}", record.model_dump(mode="json"))
            done[cid] = record
        ordered = [done[c.candidate_id] for c in candidates]
        for record in ordered:
            state.archive.add(record)
            state.stats.candidates += 1
            state.stats.candidates_failed += int(record.state is CandidateState.FAILED)
        return ordered

    @staticmethod
    def _candidate_seed(seed: int, k: int, i: int, j: int) -> int:
        return (seed * 1_000_003 + k * 10_007 + i * 101 + j) % (2**31 - 1)

    @staticmethod
    def _with_outcome(record: CandidateRecord, outcome: TrainingOutcome) -> CandidateRecord:
        return record.model_copy(update={
            "state": CandidateState.SUCCEEDED if outcome.ok else CandidateState.FAILED,
            "s": outcome.s, "s_3d": outcome.s_3d, "metrics": outcome.metrics, "error": outcome.error,
            "attempts": outcome.attempts, "artifact_dir": outcome.artifact_dir})

    def _candidates(self, state: _RunState, k: int, designs: list[DesignProposal],
                    rewards: list[RewardProposal], critiques: dict[int, Critique]) -> list[CandidateRecord]:
        by_design = {d.index: d for d in designs if d.valid}
        out = []
        for r in rewards:
            d = by_design.get(r.design_index)
            if d is None or r.source_code is None:
                continue
            out.append(CandidateRecord(
                candidate_id=_safe(f"{state.run_id}-r{k}-d{d.index}-w{r.index}")[:128],
                round=k, design_index=d.index, reward_index=r.index, params=d.params, rationale=d.description,
                reward_source=r.source_code, critique=critiques[d.index].text if d.index in critiques else ""))
        return out

    # ---- judges ------------------------------------------------------------------------------
    def _judge(self, state: _RunState, factory: RequestFactory, k: int, winner: CandidateRecord
               ) -> list[JudgeCritique]:
        others = [e.params for e in state.archive.scored() if e.candidate_id != winner.candidate_id]
        reference = self._reference_metrics(state.archive)
        training = {key: v for key, v in winner.metrics.items() if key.startswith("train_")}
        evaluation = {key: v for key, v in winner.metrics.items() if not key.startswith("train_")}
        keyed = [(f"r{k}/judge/{persona}",
                  factory.judge(k, persona, winner.params, training, evaluation, others, reference))
                 for persona in judge_personas()]

        def decoder_for(key: str):
            persona = key.split("/")[-1]
            return lambda request, result: JudgeCritique(
                persona=persona, observation=(result.value.observation if result.ok else None))

        return self._ask_batch(state.run_id, keyed, decoder_for, JudgeCritique)  # type: ignore[return-value]

    @staticmethod
    def _reference_metrics(archive: Archive) -> dict[str, float] | None:
        scored = archive.scored()
        if len(scored) < 2:
            return None
        keys = set.intersection(*(set(e.metrics) for e in scored))
        return {key: float(statistics.median(e.metrics[key] for e in scored)) for key in sorted(keys)}

    # ---- rounds ------------------------------------------------------------------------------
    def _feedback(self, state: _RunState) -> str | None:
        if state.spec.method is Method.ZERO_SHOT or not state.archive.scored():
            return None
        judges = state.judges if state.spec.method not in (Method.NO_JUDGES,) else None
        return state.archive.digest(state.spec.top_k, judges)

    def _reward_feedback(self, state: _RunState, feedback: str | None) -> str | None:
        best = state.archive.best()
        if feedback is None or best is None or best.reward_source is None:
            return feedback
        return feedback + f"\n\n## Reward code of the best candidate so far (S = {best.s:.1f})\n```python\n" \
            f"{best.reward_source}\n```"

    def _debate_round(self, state: _RunState, factory: RequestFactory, k: int) -> None:
        spec = state.spec
        record = RoundRecord(round=k)
        feedback = self._feedback(state)
        best = None if spec.method is Method.ZERO_SHOT else state.archive.best()
        archive_ctx = [] if spec.method is Method.ZERO_SHOT else state.archive.as_context(spec.top_k)
        best_params, best_score = (best.params, best.s) if best else (None, None)
        self.progress("round", {"round": k, "phase": "thesis"})
        record.theses = self._designs(state, k, "thesis", [
            (i, factory.thesis(k, i, feedback, best_params, best_score, archive_ctx)) for i in range(spec.designs)])
        if spec.method is Method.THESIS_ONLY:
            designs = record.theses
        else:
            antithesis = self._critiques(state, factory, k, "antithesis", record.theses)
            record.critiques = [antithesis[i] for i in sorted(antithesis)]
            record.syntheses = self._designs(state, k, "synthesis", [
                (t.index, factory.synthesis(k, t.index, t.params, t.description,
                                            antithesis[t.index].text if t.index in antithesis else "",
                                            best_params, best_score, archive_ctx))
                for t in record.theses if t.valid])
            designs = record.syntheses
        design_critiques = self._critiques(state, factory, k, "critique", designs)
        record.rewards = self._rewards(state, factory, k, designs, design_critiques,
                                       self._reward_feedback(state, feedback))
        record.candidates = self._train(state, k, self._candidates(state, k, designs, record.rewards,
                                                                    design_critiques))
        winner = state.archive.round_winner(k)
        record.winner_id = winner.candidate_id if winner else None
        if winner is not None and spec.method in (Method.D2C, Method.THESIS_ONLY):
            record.judges = self._judge(state, factory, k, winner)
            state.judges = [(j.persona, j.observation) for j in record.judges]
        state.rounds.append(record)

    def _single_agent_round(self, state: _RunState, factory: RequestFactory, k: int) -> None:
        """One agent proposes bodies and rewards, iteratively, with no cross-critique and no judges."""
        spec = state.spec
        record = RoundRecord(round=k)
        feedback = self._feedback(state)
        best = state.archive.best()
        best_params, best_score = (best.params, best.s) if best else (None, None)
        record.theses = self._designs(state, k, "thesis", [
            (i, factory.thesis(k, i, feedback, best_params, best_score, state.archive.as_context(spec.top_k),
                               role="single_agent")) for i in range(spec.designs)])
        record.rewards = self._rewards(state, factory, k, record.theses, {}, self._reward_feedback(state, feedback),
                                       role="single_agent")
        record.candidates = self._train(state, k, self._candidates(state, k, record.theses, record.rewards, {}))
        winner = state.archive.round_winner(k)
        record.winner_id = winner.candidate_id if winner else None
        state.rounds.append(record)

    def _default_round(self, state: _RunState) -> None:
        task = get_task(state.spec.task)
        record = RoundRecord(round=1, notes=["Default: the stock design with the stock reward"])
        candidate = CandidateRecord(candidate_id=_safe(f"{state.run_id}-default")[:128], round=1, design_index=0,
                                    reward_index=0, params=list(task.design_space.default),
                                    rationale="stock design", reward_source=None)
        record.candidates = self._train(state, 1, [candidate])
        record.winner_id = candidate.candidate_id
        state.rounds.append(record)
