"""The robustness evaluation on real MJX training (services/trainer_worker/robustness.py)."""

from __future__ import annotations

import math

import pytest

from services.trainer_worker.hyperparams import Budget
from services.trainer_worker.job import TrainingJob
from shared.tasks import get_task


@pytest.mark.slow
@pytest.mark.timeout(2400)
def test_robustness_of_the_stock_design_at_smoke_budget_is_finite_and_reproducible(tmp_path):
    from services.orchestrator.trainers import outcome_from_result
    from services.trainer_worker import policy_io
    from services.trainer_worker.batched.runner import run_batch
    from services.trainer_worker.robustness import evaluate_robustness

    task = get_task("swimmer")
    job = TrainingJob(candidate_id="stock", task="swimmer", params=list(task.design_space.default),
                      budget=Budget(profile="smoke"), seed=0, artifact_dir=str(tmp_path / "stock"), robustness="default")
    (result,) = run_batch([job]).results
    r = result.robustness
    assert r is not None and r.profile == "dr-default@1" and r.models == 8 and r.episodes == 32
    assert len(r.s_perturbed) == 8 and all(math.isfinite(s) and s >= 0 for s in r.s_perturbed)
    assert r.s_nominal == result.s and r.s_p10 <= r.s_mean <= max(r.s_perturbed)
    assert r.robustness is not None and math.isfinite(r.robustness) and r.robustness == r.s_p10 / result.s
    # The perturbations differ, so the scores do too (the policy met eight different bodies).
    assert len({round(s, 6) for s in r.s_perturbed}) > 1
    # The stored policy, evaluated again, gives the same figures: the protocol is deterministic.
    make_policy, params = policy_io.load_policy(tmp_path / "stock" / result.policy.file, result.policy)
    again = evaluate_robustness("swimmer", (tmp_path / "stock" / "design.xml").read_text(), job.hyperparams(),
                                result.policy, params, job.seed, result.s, job.robustness_profile())
    assert again.s_perturbed == pytest.approx(r.s_perturbed, rel=1e-5)
    metrics = outcome_from_result(result, str(tmp_path / "stock")).metrics
    assert metrics["robust_s_p10"] == r.s_p10 and metrics["robust_s_7"] == r.s_perturbed[7]
