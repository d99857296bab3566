"""The paper's baselines on the same engine, archive, step store and trainers.

- `eureka`: reward search on the stock body — `rounds` iterations of `designs × rewards` samples,
  each iteration mutating the previous best reward in context with a reflection on its training
  statistics (Eureka's evolutionary search).
- `bo`: morphology search with the stock reward — a Gaussian process (Matérn 5/2) with expected
  improvement (scikit-optimize, as the paper used), 10 random points then batches of `designs`
  until `rounds × designs × rewards` evaluations; invalid proposals score S = 0 and are kept in
  the GP.
- `robomore`: coarse stage of 25 designs × 5 rewards ranked by S per unit body volume, then a
  fine stage alternating design refinement (new bodies under the best reward) and reward
  refinement (new rewards on the best body), `rounds - 1` times.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

from services.orchestrator.engine.prompt_templates import render
from services.orchestrator.engine.records import CandidateRecord, DesignProposal, RoundRecord
from services.orchestrator.engine.spec import Method
from shared.design_features import body_volume
from shared.tasks import get_task

if TYPE_CHECKING:
    from services.orchestrator.engine.agents import RequestFactory
    from services.orchestrator.engine.engine import Engine, _RunState

BO_RANDOM_POINTS = 10
ROBOMORE_COARSE_DESIGNS = 25
ROBOMORE_COARSE_REWARDS = 5


def run(engine: Engine, state: _RunState, factory: RequestFactory) -> None:
    {Method.EUREKA: _eureka, Method.BO: _bo, Method.ROBOMORE: _robomore}[state.spec.method](engine, state, factory)


def _stock_design(state: _RunState) -> DesignProposal:
    task = get_task(state.spec.task)
    return DesignProposal(phase="stock", index=0, params=list(task.design_space.default), description="stock design")


def _statistics(candidate: CandidateRecord) -> str:
    lines = [f"task score S: {candidate.s:.1f}" if candidate.s is not None else "task score S: training failed"]
    for key, value in sorted(candidate.metrics.items()):
        lines.append(f"{key}: {value:.4g}")
    return "\n".join(lines)


def _eureka(engine: Engine, state: _RunState, factory: RequestFactory) -> None:
    spec = state.spec
    body = _stock_design(state)
    samples = spec.designs * spec.rewards
    for k in range(1, spec.rounds + 1):
        record = RoundRecord(round=k, notes=[f"Eureka iteration {k}: {samples} reward samples on the stock body"])
        best = state.archive.best()
        feedback = None
        if best is not None and best.reward_source is not None:
            feedback = render("eureka_feedback", iteration=k, reward_code=best.reward_source,
                              statistics=_statistics(best))
        # All samples of an iteration are one design's rewards (design index 0, sample j).
        spread = state.spec.model_copy(update={"rewards": samples})
        sub_state = _with_spec(state, spread)
        record.rewards = engine._rewards(sub_state, factory, k, [body], {}, feedback)
        record.candidates = engine._train(state, k, engine._candidates(state, k, [body], record.rewards, {}))
        winner = state.archive.round_winner(k)
        record.winner_id = winner.candidate_id if winner else None
        state.rounds.append(record)


def _with_spec(state: _RunState, spec) -> _RunState:
    from dataclasses import replace

    return replace(state, spec=spec)


def _bo(engine: Engine, state: _RunState, factory: RequestFactory) -> None:
    from skopt import Optimizer

    spec = state.spec
    task = get_task(spec.task)
    space = task.design_space
    total = spec.rounds * spec.designs * spec.rewards
    optimizer = Optimizer([(p.low, p.high) for p in space.parameters], base_estimator="GP", acq_func="EI",
                          n_initial_points=min(BO_RANDOM_POINTS, total), random_state=spec.seed)
    evaluated, k = 0, 0
    while evaluated < total:
        k += 1
        batch = min(BO_RANDOM_POINTS if k == 1 else spec.designs, total - evaluated)
        key = f"r{k}/bo/ask"
        stored = engine.store.get(state.run_id, key)
        points = stored["points"] if stored else [list(map(float, x)) for x in optimizer.ask(n_points=batch)]
        if not stored:
            engine.store.put(state.run_id, key, {"points": points})
        record = RoundRecord(round=k, notes=[f"BO batch {k}: {len(points)} points "
                                             f"({'random' if k == 1 else 'GP Matérn-5/2 + EI'})"])
        designs, invalid = [], []
        for i, x in enumerate(points):
            issues = space.validate(x)
            proposal = DesignProposal(phase="bo", index=i, params=None if issues else x,
                                      errors=[j.message for j in issues], description="BO proposal")
            (invalid if issues else designs).append(proposal)
            record.syntheses.append(proposal)
            state.stats.design_proposals += 1
            state.stats.design_first_attempt_ok += int(not issues)
        candidates = [CandidateRecord(candidate_id=f"{state.run_id}-r{k}-d{d.index}-w0"[:128], round=k,
                                      design_index=d.index, reward_index=0, params=d.params, rationale="BO proposal",
                                      reward_source=None) for d in designs]
        record.candidates = engine._train(state, k, candidates)
        scores = {c.design_index: (c.s if c.s is not None else 0.0) for c in record.candidates}
        # Minimise -S; invalid proposals (and failed trainings) count as S = 0 and stay in the GP.
        optimizer.tell(points, [-scores.get(i, 0.0) for i in range(len(points))])
        evaluated += len(points)
        winner = state.archive.round_winner(k)
        record.winner_id = winner.candidate_id if winner else None
        record.notes.append(f"{len(invalid)} invalid proposals scored 0")
        state.rounds.append(record)


def _robomore(engine: Engine, state: _RunState, factory: RequestFactory) -> None:
    spec = state.spec
    task = get_task(spec.task)
    # Coarse stage: 25 bodies, 5 rewards each, one LLM alternating the roles.
    record = RoundRecord(round=1, notes=["RoboMoRe coarse stage: 25 designs x 5 rewards, ranked by S per unit "
                                         "body volume"])
    coarse = spec.model_copy(update={"designs": ROBOMORE_COARSE_DESIGNS, "rewards": ROBOMORE_COARSE_REWARDS})
    coarse_state = _with_spec(state, coarse)
    record.theses = engine._designs(coarse_state, 1, "thesis", [
        (i, factory.thesis(1, i, render("robomore_coarse", index=i + 1, count=ROBOMORE_COARSE_DESIGNS), None, None, []))
        for i in range(ROBOMORE_COARSE_DESIGNS)])
    record.rewards = engine._rewards(coarse_state, factory, 1, record.theses, {}, None)
    record.candidates = engine._train(state, 1, engine._candidates(state, 1, record.theses, record.rewards, {}))
    volumes = {c.candidate_id: body_volume(task, c.params) for c in record.candidates}
    efficiency = sorted((c for c in record.candidates if c.s is not None),
                        key=lambda c: (-(c.s / volumes[c.candidate_id]), c.candidate_id))
    record.winner_id = efficiency[0].candidate_id if efficiency else None
    record.notes.append("coarse ranking (S per unit volume): " + json.dumps(
        [[c.candidate_id, round(c.s / volumes[c.candidate_id], 3)] for c in efficiency[:5]]))
    state.rounds.append(record)
    anchor = efficiency[0] if efficiency else None
    # Fine stage: alternate design refinement and reward refinement around the anchor.
    for k in range(2, spec.rounds + 1):
        if anchor is None:
            break
        record = RoundRecord(round=k)
        best = state.archive.best()
        feedback = state.archive.digest(spec.top_k)
        if k % 2 == 0:
            record.notes.append("fine stage: design refinement under the anchor's reward")
            record.syntheses = engine._designs(state, k, "synthesis", [
                (i, factory.synthesis(k, i, anchor.params, anchor.rationale, "", best.params if best else None,
                                      best.s if best else None, state.archive.as_context(spec.top_k)))
                for i in range(spec.designs)])
            rewards = [_reuse_reward(d.index, anchor) for d in record.syntheses if d.valid]
            record.candidates = engine._train(state, k, engine._candidates(state, k, record.syntheses, rewards, {}))
        else:
            record.notes.append("fine stage: reward refinement on the anchor's body")
            body = DesignProposal(phase="anchor", index=0, params=anchor.params, description=anchor.rationale)
            fine = _with_spec(state, spec.model_copy(update={"rewards": spec.designs}))
            record.rewards = engine._rewards(fine, factory, k, [body], {}, feedback)
            record.candidates = engine._train(state, k, engine._candidates(state, k, [body], record.rewards, {}))
        winner = state.archive.round_winner(k)
        record.winner_id = winner.candidate_id if winner else None
        if winner is not None and winner.score > anchor.score:
            anchor = winner
        state.rounds.append(record)


def _reuse_reward(design_index: int, anchor: CandidateRecord):
    from services.orchestrator.engine.records import RewardProposal

    return RewardProposal(design_index=design_index, index=0, source_code=anchor.reward_source, first_attempt_ok=True)
