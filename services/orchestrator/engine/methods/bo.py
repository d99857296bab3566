"""BO: morphology search with the stock reward — a Gaussian process (Matérn 5/2) with expected
improvement (scikit-optimize, as the paper used), 10 random points then batches of `designs` until
`rounds × designs × rewards` evaluations; invalid proposals score S = 0 and are kept in the GP."""

from __future__ import annotations

from services.orchestrator.engine import step_keys
from services.orchestrator.engine.records import CandidateRecord, DesignProposal, RoundRecord
from services.orchestrator.engine.steps import RoundSteps, candidate_id
from shared.stability import validate_design
from shared.tasks import get_task

RANDOM_POINTS = 10


def run(steps: RoundSteps) -> None:
    from skopt import Optimizer
    from threadpoolctl import threadpool_limits

    spec = steps.spec
    task = get_task(spec.task)
    space = task.design_space
    total = spec.rounds * spec.designs * spec.rewards
    optimizer = Optimizer([(p.low, p.high) for p in space.parameters], base_estimator="GP", acq_func="EI",
                          n_initial_points=min(RANDOM_POINTS, total), random_state=spec.seed)
    evaluated, k = 0, 0
    while evaluated < total:
        k += 1
        steps.check_stop(f"BO batch {k}")
        batch = min(RANDOM_POINTS if k == 1 else spec.designs, total - evaluated)
        key = step_keys.bo_ask(k)
        stored = steps.stored(key)
        if stored:
            points = stored["points"]
        else:
            # The GP's matrices are tiny (<= 80 points): threaded BLAS only contends with the trainers' threads
            # (seen: 7x slower asks on a loaded 2-core machine).
            with threadpool_limits(limits=1):
                points = [list(map(float, x)) for x in optimizer.ask(n_points=batch)]
        if not stored:
            steps.store_step(key, {"points": points})
        record = RoundRecord(round=k, notes=[f"BO batch {k}: {len(points)} points "
                                             f"({'random' if k == 1 else 'GP Matérn-5/2 + EI'})"])
        designs, invalid = [], []
        for i, x in enumerate(points):
            issues = validate_design(task, x, spec.physics)  # the rules, then the stability screen
            proposal = DesignProposal(phase="bo", index=i, params=None if issues else x,
                                      errors=[j.message for j in issues], description="BO proposal")
            (invalid if issues else designs).append(proposal)
            record.syntheses.append(proposal)
            steps.count_design(proposal)
        candidates = [CandidateRecord(candidate_id=candidate_id(steps.state.run_id, k, d.index, 0), round=k,
                                      design_index=d.index, reward_index=0, params=d.params,
                                      rationale="BO proposal", reward_source=None) for d in designs]
        record.candidates = steps.train(k, candidates)
        scores = {c.design_index: (c.s if c.s is not None else 0.0) for c in record.candidates}
        # Minimise -S; invalid proposals (and failed trainings) count as S = 0 and stay in the GP.
        with threadpool_limits(limits=1):
            optimizer.tell(points, [-scores.get(i, 0.0) for i in range(len(points))])
        evaluated += len(points)
        record.notes.append(f"{len(invalid)} invalid proposals scored 0")
        steps.finish_round(record, require_trained=False)  # the GP learns from invalid points (S = 0) too
