"""The round steps every method is built of, over the engine's ports: ask for designs, critiques and
reward programs, train candidates, judge the winner, close the round.

Each step is memoised in the step store under its key (engine/step_keys.py) before the next one
starts, and read back instead of recomputed when a run is resumed or replayed. The methods
(engine/methods/) compose these steps; they never touch the ports themselves.
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import BaseModel

from services.llm_gateway import LLMRequest, LLMResult
from services.orchestrator.engine import step_keys
from services.orchestrator.engine.agents import RequestFactory
from services.orchestrator.engine.archive import Archive
from services.orchestrator.engine.ports import LLMPort, StepStore, TrainerPort, TrainingOutcome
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
from services.orchestrator.engine.selection import Selection
from services.orchestrator.engine.spec import RunSpec
from services.trainer_worker.hyperparams import Budget, resolve
from services.trainer_worker.job import TrainingJob
from shared.design_features import design_features

Progress = Callable[[str, dict], None]


class RunCancelled(Exception):
    """Raised between steps when the engine's `should_stop` hook says so; every finished step is stored."""

    def __init__(self, run_id: str, where: str):
        super().__init__(f"run {run_id!r} stopped before {where}")
        self.run_id = run_id
        self.where = where


class RoundTrainedNothing(RuntimeError):
    """A round in which no candidate trained, the fallbacks included: the run ends failed, saying why."""

    def __init__(self, round_index: int, reasons: list[str]):
        detail = "; ".join(reasons[:5]) + (f"; and {len(reasons) - 5} more" if len(reasons) > 5 else "")
        super().__init__(f"round {round_index} trained no candidate" + (f": {detail}" if detail else
                                                                         " (no candidate could be formed)"))
        self.round_index = round_index
        self.reasons = reasons


def safe_name(text: str) -> str:
    """Text as a file and step-key name (artifact folders, candidate ids)."""
    return re.sub(r"[^A-Za-z0-9._-]", "-", text)


def candidate_id(run_id: str, round_index: int, design_index: int, reward_index: int) -> str:
    return safe_name(f"{run_id}-r{round_index}-d{design_index}-w{reward_index}")[:128]


_CANDIDATE_SLOT = re.compile(r"-r(\d+)-d(\d+)-w(\d+)$")


def candidate_slot(candidate: str, fallback_round: int) -> tuple[int, int, int]:
    """(round, design index, reward index) read back from `candidate_id(...)`; (fallback_round, 0, 0) for ids
    the engine did not make that way (Default's, experiments' retrainings)."""
    match = _CANDIDATE_SLOT.search(candidate)
    if match is None:
        return fallback_round, 0, 0
    return int(match.group(1)), int(match.group(2)), int(match.group(3))


def candidate_seed(seed: int, round_index: int, design_index: int, reward_index: int) -> int:
    """The training seed of a candidate: fixed by the run's seed and the candidate's slot."""
    return (seed * 1_000_003 + round_index * 10_007 + design_index * 101 + reward_index) % (2**31 - 1)


@dataclass
class RunState:
    """What a run has so far: its archive, finished rounds, reliability counts and the last judges' critiques."""

    spec: RunSpec
    run_id: str
    archive: Archive = field(default_factory=Archive)
    rounds: list[RoundRecord] = field(default_factory=list)
    stats: ReliabilityStats = field(default_factory=ReliabilityStats)
    judges: list[tuple[str, str | None]] = field(default_factory=list)

    def __post_init__(self):
        self.archive.selection = Selection(self.spec.select)  # the run's winner rule (engine/selection.py)


class RoundSteps:
    """The steps of one run. `factory` builds the agents' requests; the ports do the work."""

    def __init__(self, state: RunState, factory: RequestFactory, llm: LLMPort, trainer: TrainerPort,
                 store: StepStore, artifact_root: Path, progress: Progress,
                 should_stop: Callable[[], bool] | None = None):
        self.state = state
        self.factory = factory
        self.llm = llm
        self.trainer = trainer
        self.store = store
        self.artifact_root = artifact_root
        self.progress = progress
        self.should_stop = should_stop

    @property
    def spec(self) -> RunSpec:
        return self.state.spec

    @property
    def archive(self) -> Archive:
        return self.state.archive

    def check_stop(self, where: str) -> None:
        """The cancellation hook: checked between steps, never inside one."""
        if self.should_stop is not None and self.should_stop():
            raise RunCancelled(self.state.run_id, where)

    def stored(self, key: str) -> dict | None:
        return self.store.get(self.state.run_id, key)

    def store_step(self, key: str, payload: dict) -> None:
        self.store.put(self.state.run_id, key, payload)

    # ---- LLM phases ----------------------------------------------------------------------------
    def ask(self, keyed: Sequence[tuple[str, LLMRequest]],
            decoder_for: Callable[[str], Callable[[LLMRequest, LLMResult], BaseModel]],
            model: type[BaseModel]) -> list[BaseModel]:
        """Answer each (key, request): from the store when done before, else the LLM, all at once."""
        out: dict[str, BaseModel] = {}
        todo = []
        for key, request in keyed:
            stored = self.stored(key)
            if stored is not None:
                out[key] = model.model_validate(stored)
            else:
                todo.append((key, request))
        if todo:
            self.check_stop(todo[0][0])
            results = self.llm.complete_many([r for _, r in todo])
            for (key, request), result in zip(todo, results, strict=True):
                record = decoder_for(key)(request, result)
                self.store_step(key, record.model_dump(mode="json"))
                out[key] = record
        return [out[key] for key, _ in keyed]

    def designs(self, k: int, phase: str, requests: Sequence[tuple[int, LLMRequest]]) -> list[DesignProposal]:
        """Design proposals (thesis or synthesis), validated and repaired by the gateway; counted."""
        keyed = [(step_keys.design(k, phase, i), r) for i, r in requests]

        def decoder_for(key: str):
            index = step_keys.parse(key).index

            def decode(request: LLMRequest, result: LLMResult) -> DesignProposal:
                errors = [e for a in result.attempts for e in a.errors]
                value = result.value if result.ok else None
                return DesignProposal(phase=phase, index=index, params=list(value.parameters) if value else None,
                                      description=value.description if value else "",
                                      attempts=len(result.attempts), errors=errors, source=result.model or "")

            return decode

        results = self.ask(keyed, decoder_for, DesignProposal)
        for p in results:
            self.count_design(p)
            self.progress("design", {"round": k, "phase": phase, "index": p.index, "valid": p.valid})
        return results  # type: ignore[return-value]

    def count_design(self, p: DesignProposal) -> None:
        self.state.stats.count_design(p)

    def critiques(self, k: int, phase: str, designs: Sequence[DesignProposal]) -> dict[int, Critique]:
        """The control agent's one-sentence critique of each valid design (antithesis, or before rewards)."""
        task = self.factory.task
        reference = design_features(task, task.design_space.default).as_context()
        keyed = []
        for d in designs:
            if d.valid:
                physics = design_features(task, d.params).as_context()
                keyed.append((step_keys.critique(k, phase, d.index),
                              self.factory.critique(k, d.index, phase, d.params, physics, reference)))

        def decoder_for(key: str):
            index = step_keys.parse(key).index
            return lambda request, result: Critique(index=index, text=str(result.value) if result.ok else "")

        critiques = self.ask(keyed, decoder_for, Critique)
        return {c.index: c for c in critiques}  # type: ignore[attr-defined]

    def rewards(self, k: int, designs: Sequence[DesignProposal], critiques: dict[int, Critique],
                feedback: str | None, *, per_design: int | None = None, role: str = "reward") -> list[RewardProposal]:
        """`per_design` (default: the spec's N_r) reward programs for each valid design, checked and repaired."""
        count = self.spec.rewards if per_design is None else per_design
        keyed = []
        for d in designs:
            if not d.valid:
                continue
            critique = critiques[d.index].text if d.index in critiques else ""
            for j in range(count):
                keyed.append((step_keys.reward(k, d.index, j),
                              self.factory.reward(k, d.index, j, d.params, critique, feedback, role=role)))

        def decoder_for(key: str):
            parsed = step_keys.parse(key)

            def decode(request: LLMRequest, result: LLMResult) -> RewardProposal:
                errors = [e for a in result.attempts for e in a.errors]
                first_ok = bool(result.attempts) and not result.attempts[0].errors
                return RewardProposal(design_index=parsed.index, index=parsed.sample,
                                      source_code=result.value if result.ok else None,
                                      attempts=len(result.attempts), first_attempt_ok=first_ok, errors=errors,
                                      model=result.model or "")

            return decode

        rewards = self.ask(keyed, decoder_for, RewardProposal)
        for r in rewards:
            self.state.stats.count_reward(r)  # type: ignore[arg-type]
        return rewards  # type: ignore[return-value]

    # ---- fallbacks ------------------------------------------------------------------------------
    def with_design_fallback(self, record: RoundRecord, phase: str,
                             designs: Sequence[DesignProposal]) -> list[DesignProposal]:
        """`designs` when one of them is valid; else they plus one stand-in, so that the round still trains
        something: the archive's best design (the stock design before anything was scored), labelled as a
        fallback, in a slot of its own (index len(designs))."""
        if any(d.valid for d in designs):
            return list(designs)
        best = self.archive.best()
        params = list(best.params) if best is not None else list(self.factory.task.design_space.default)
        source = f"the archive's best design ({best.candidate_id}, S = {best.s:.1f})" if best else "the stock design"
        why = (f"fallback: no valid {phase} design in round {record.round} ({len(designs)} proposed"
               f"{', all invalid' if designs else '; every thesis was invalid'}); {source} stands in")
        record.notes.append(why)
        self.state.stats.design_fallbacks += 1
        return [*designs, DesignProposal(phase=phase, index=len(designs), params=params, description=why,
                                         source="fallback")]

    # ---- candidates and training ------------------------------------------------------------------
    def candidates(self, k: int, designs: Sequence[DesignProposal], rewards: Sequence[RewardProposal],
                   critiques: dict[int, Critique], record: RoundRecord | None = None) -> list[CandidateRecord]:
        """One candidate per (valid design, passed reward program). A valid design whose every program was
        discarded trains with the task's stock reward instead, labelled as a fallback (counted, and noted in
        `record`): a design the agents chose is never dropped for want of a reward."""
        by_design = {d.index: d for d in designs if d.valid}
        out = []
        for r in rewards:
            d = by_design.get(r.design_index)
            if d is None or r.source_code is None:
                continue
            out.append(self.candidate(k, d, r.index, r.source_code, critiques,
                                       fallback="design: " + d.description if d.source == "fallback" else None))
        trained = {c.design_index for c in out}
        for d in by_design.values():
            asked = [r for r in rewards if r.design_index == d.index]
            if d.index in trained or not asked:
                continue
            why = f"fallback: all {len(asked)} reward programs for design {d.index} were discarded; the stock reward " \
                  "stands in"
            if record is not None:
                record.notes.append(f"round {k}: {why}")
            self.state.stats.reward_fallbacks += 1
            out.append(self.candidate(k, d, asked[0].index, None, critiques, fallback=why))
        return out

    def candidate(self, k: int, d: DesignProposal, reward_index: int, source: str | None,
                  critiques: dict[int, Critique], fallback: str | None = None) -> CandidateRecord:
        """The candidate of design `d` with reward program `source` (None: the task's stock reward)."""
        return CandidateRecord(candidate_id=candidate_id(self.state.run_id, k, d.index, reward_index), round=k,
                               design_index=d.index, reward_index=reward_index, params=d.params,
                               rationale=d.description, reward_source=source,
                               critique=critiques[d.index].text if d.index in critiques else "", fallback=fallback,
                               physics=self.spec.physics)

    def job_for(self, c: CandidateRecord) -> TrainingJob:
        return TrainingJob(candidate_id=c.candidate_id, task=self.spec.task, params=c.params,
                           reward_source=c.reward_source, budget=Budget(profile=self.spec.budget),
                           physics=self.spec.physics,
                           seed=candidate_seed(self.spec.seed, c.round, c.design_index, c.reward_index),
                           robustness=self.spec.robustness,
                           artifact_dir=str(self.artifact_root / safe_name(self.state.run_id) / c.candidate_id))

    def train(self, k: int, candidates: Sequence[CandidateRecord]) -> list[CandidateRecord]:
        """Train the round's candidates that have no stored result (all in one call: the trainer batches
        them); store each as it finishes; add every one to the archive, in the given order.

        With the spec's `schedule = "halving"`, the candidates go through successive halving first
        (`halving`): those it stops keep their rung's S in `s_rung` and no `s`; the rest train to the
        full budget here."""
        stopped: dict[str, CandidateRecord] = {}
        if self.spec.schedule == "halving":
            stopped = self.halving(k, candidates)
        full = self._train_full(k, [c for c in candidates if c.candidate_id not in stopped])
        by_id = {**stopped, **{r.candidate_id: r for r in full}}
        ordered = [by_id[c.candidate_id] for c in candidates]
        for record in ordered:
            self.archive.add(record)
            self.state.stats.count_candidate(record)
        return ordered

    def rung_steps(self) -> list[int]:
        """Env steps of the halving rungs: budget/eta^R, ..., budget/eta (R = the spec's halving_rungs)."""
        total = resolve(self.spec.task, Budget(profile=self.spec.budget)).num_timesteps
        eta, rungs = self.spec.halving_eta, self.spec.halving_rungs
        return [max(1, total // eta ** (rungs - j)) for j in range(rungs)]

    def halving(self, k: int, candidates: Sequence[CandidateRecord]) -> dict[str, CandidateRecord]:
        """Successive halving of a round's candidates: at every rung the live candidates train to its step
        target (continuing from their checkpoints) and the top ceil(n/eta) by S at the rung live on; the
        others are stopped there (final records: `stopped_rung`, `s_rung`, `env_steps`, no `s`), failed ones
        fail. Returns the stopped and failed candidates' records (stored under their train keys); the
        survivors train to the full budget afterwards, so the round's winner has a full-budget S."""
        eta = self.spec.halving_eta
        finished: dict[str, CandidateRecord] = {}
        # Every decision is recomputed from the memoised rung outcomes, so a resumed run decides as before.
        alive = list(candidates)
        for j, target in enumerate(self.rung_steps()):
            if len(alive) <= 1:
                break
            outcomes = self._train_rung(k, j, target, alive)
            # A trainer that cannot stop early (the local one, brax's ppo.train) trained to the full budget:
            # that candidate is done, with a full-budget S, and is not ranked against rung scores.
            for c in alive:
                o = outcomes[c.candidate_id]
                if o.ok and not o.partial:
                    record = with_outcome(c, o)
                    if self.stored(step_keys.train(k, c.candidate_id)) is None:
                        self.store_step(step_keys.train(k, c.candidate_id), record.model_dump(mode="json"))
                    finished[c.candidate_id] = record
            alive = [c for c in alive if c.candidate_id not in finished]
            if not alive:
                break
            ok = sorted((c for c in alive if outcomes[c.candidate_id].ok and outcomes[c.candidate_id].s is not None),
                        key=lambda c: (-(outcomes[c.candidate_id].s or 0.0), c.candidate_id))
            keep = {c.candidate_id for c in ok[:max(1, -(-len(alive) // eta))]}
            for c in alive:
                if c.candidate_id in keep:
                    continue
                o = outcomes[c.candidate_id]
                # The rung's figures also go into metrics, which the database and the API show as they are.
                metrics = {**o.metrics, "halving_stopped_rung": float(j),
                           **({"halving_s_rung": o.s} if o.ok and o.s is not None else {}),
                           **({"train_env_steps": float(o.env_steps)} if o.env_steps is not None else {})}
                record = with_outcome(c, o).model_copy(update={"s": None, "s_3d": None, "stopped_rung": j,
                                                               "s_rung": o.s if o.ok else None, "metrics": metrics})
                if self.stored(step_keys.train(k, c.candidate_id)) is None:  # resumed: decided and stored before
                    self.store_step(step_keys.train(k, c.candidate_id), record.model_dump(mode="json"))
                finished[c.candidate_id] = record
                self.progress("candidate", {"round": k, "candidate_id": c.candidate_id, "s": None,
                                            "s_rung": record.s_rung, "rung": j, "state": record.state.value})
            self.progress("rung", {"round": k, "rung": j, "steps": target, "trained": len(alive),
                                   "continue": sorted(keep)})
            alive = [c for c in alive if c.candidate_id in keep]
        return finished

    def _train_rung(self, k: int, j: int, target: int, alive: Sequence[CandidateRecord]) -> dict[str, TrainingOutcome]:
        """Outcomes of training `alive` to `target` env steps (memoised per candidate under r{k}/rung/{j}/...)."""
        out: dict[str, TrainingOutcome] = {}
        jobs = []
        for c in alive:
            stored = self.stored(step_keys.rung(k, j, c.candidate_id))
            if stored is not None:
                out[c.candidate_id] = TrainingOutcome.model_validate(stored)
            else:
                jobs.append(self.job_for(c).model_copy(update={"stop_at_steps": target}))
        if jobs:
            self.check_stop(f"r{k}/rung/{j}")
            self.progress("training", {"round": k, "candidates": len(jobs), "rung": j, "steps": target})
            for outcome in self.trainer.train(jobs):
                self.store_step(step_keys.rung(k, j, outcome.candidate_id), outcome.model_dump(mode="json"))
                out[outcome.candidate_id] = outcome
        for c in alive:
            if c.candidate_id not in out:
                out[c.candidate_id] = TrainingOutcome(candidate_id=c.candidate_id, ok=False,
                                                      error="the trainer pool returned no result")
        return out

    def _train_full(self, k: int, candidates: Sequence[CandidateRecord]) -> list[CandidateRecord]:
        """The candidates trained to the full budget (stored results read back), in the given order."""
        done: dict[str, CandidateRecord] = {}
        jobs = []
        for c in candidates:
            stored = self.stored(step_keys.train(k, c.candidate_id))
            if stored is not None:
                done[c.candidate_id] = CandidateRecord.model_validate(stored)
            else:
                jobs.append(self.job_for(c))
        by_id = {c.candidate_id: c for c in candidates}
        if jobs:
            self.check_stop(f"r{k}/train")
            self.progress("training", {"round": k, "candidates": len(jobs)})
            for outcome in self.trainer.train(jobs):
                record = with_outcome(by_id[outcome.candidate_id], outcome)
                self.store_step(step_keys.train(k, record.candidate_id), record.model_dump(mode="json"))
                done[record.candidate_id] = record
                self.progress("candidate", {"round": k, "candidate_id": record.candidate_id, "s": record.s,
                                            "state": record.state.value})
                if len(done) < len(candidates):
                    self.check_stop(f"r{k}/train (after {record.candidate_id})")
        for c in candidates:  # a pool that lost a job must say so; never drop a candidate silently
            if c.candidate_id not in done:
                record = c.model_copy(update={"state": CandidateState.FAILED,
                                              "error": "the trainer pool returned no result"})
                self.store_step(step_keys.train(k, c.candidate_id), record.model_dump(mode="json"))
                done[c.candidate_id] = record
        return [done[c.candidate_id] for c in candidates]

    # ---- judges and feedback ----------------------------------------------------------------------
    def judge(self, k: int, winner: CandidateRecord) -> list[JudgeCritique]:
        """The four judges' critiques of the round's winner; kept for the next round's digest."""
        archive = self.archive
        others = [e.params for e in archive.scored() if e.candidate_id != winner.candidate_id]
        reference = reference_metrics(archive)
        training = {key: v for key, v in winner.metrics.items() if key.startswith("train_")}
        evaluation = {key: v for key, v in winner.metrics.items() if not key.startswith("train_")}
        keyed = [(step_keys.judge(k, persona),
                  self.factory.judge(k, persona, winner.params, training, evaluation, others, reference))
                 for persona in judge_personas()]

        def decoder_for(key: str):
            persona = step_keys.parse(key).name
            return lambda request, result: JudgeCritique(
                persona=persona, observation=(result.value.observation if result.ok else None))

        judges = self.ask(keyed, decoder_for, JudgeCritique)
        self.state.judges = [(j.persona, j.observation) for j in judges]  # type: ignore[attr-defined]
        return judges  # type: ignore[return-value]

    def digest(self, *, judges: bool = True) -> str | None:
        """The top-k archive with scores (and the last judges' critiques) for the next round; None before
        anything was scored."""
        if not self.archive.scored():
            return None
        return self.archive.digest(self.spec.top_k, self.state.judges if judges else None)

    def reward_feedback(self, feedback: str | None) -> str | None:
        """The digest plus the best candidate's reward code (what the control agent refines)."""
        best = self.archive.best()
        if feedback is None or best is None or best.reward_source is None:
            return feedback
        return feedback + f"\n\n## Reward code of the best candidate so far (S = {best.s:.1f})\n```python\n" \
            f"{best.reward_source}\n```"

    # ---- the end of a round -------------------------------------------------------------------------
    def finish_round(self, record: RoundRecord, winner: CandidateRecord | None = None, *,
                     require_trained: bool = True) -> RoundRecord:
        """Close the round: its winner (the archive's argmax S of the round unless the method chose one),
        stored as the engine's decision (`r{k}/round`), then kept in the run's rounds.

        A round in which no candidate trained (fallbacks included) raises RoundTrainedNothing with the
        candidates' errors: such a run is not a success. `require_trained=False` for methods that go on
        by design after an empty round (BO: invalid points score 0 in the GP)."""
        if require_trained and not any(c.state is CandidateState.SUCCEEDED for c in record.candidates):
            self.state.rounds.append(record)
            raise RoundTrainedNothing(record.round, [f"{c.candidate_id}: {c.error or 'failed'}"
                                                      for c in record.candidates])
        if winner is None and record.winner_id is None:
            winner = self.archive.round_winner(record.round)
        if winner is not None:
            record.winner_id = winner.candidate_id
        chosen = next((c for c in record.candidates if c.candidate_id == record.winner_id), None)
        self.store_step(step_keys.round_result(record.round), {
            "winner_id": record.winner_id, "best_s": chosen.s if chosen is not None else None})
        self.state.rounds.append(record)
        return record


def with_outcome(record: CandidateRecord, outcome: TrainingOutcome) -> CandidateRecord:
    return record.model_copy(update={
        "state": CandidateState.SUCCEEDED if outcome.ok else CandidateState.FAILED,
        "s": outcome.s, "s_3d": outcome.s_3d, "metrics": outcome.metrics, "error": outcome.error,
        "attempts": outcome.attempts, "artifact_dir": outcome.artifact_dir, "worker": outcome.worker,
        "program_call": outcome.program_call, "env_steps": outcome.env_steps})


def reference_metrics(archive: Archive) -> dict[str, float] | None:
    """The archive's median of each evaluation metric (what the judges compare the winner with)."""
    scored = archive.scored()
    if len(scored) < 2:
        return None
    keys = set.intersection(*(set(e.metrics) for e in scored))
    return {key: float(statistics.median(e.metrics[key] for e in scored)) for key in sorted(keys)}
