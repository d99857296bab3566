"""The robustness fields over REST (issue #20): /archive's select and Pareto front, each candidate's figures,
and a `select = pareto` run whose round winners are the engine's Pareto tie-break."""

from __future__ import annotations

from service_fakes import FormulaTrainer
from service_helpers import run_spec, wait_state

from services.orchestrator.engine import selection
from services.orchestrator.engine.records import CandidateRecord, CandidateState


class RobustFormulaTrainer(FormulaTrainer):
    """FormulaTrainer plus the robustness figures trainers.robustness_metrics records, by formula: a body keeps
    less of its S under perturbation the larger its first parameter; efficiency falls with S."""

    def train(self, jobs):
        by_id = {j.candidate_id: j for j in jobs}
        for outcome in super().train(jobs):
            job = by_id[outcome.candidate_id]
            if outcome.ok and job.robustness_profile() is not None:
                keep = 1.0 / (1.0 + 10 * abs(job.params[0]))
                perturbed = [outcome.s * keep * f for f in (0.8, 0.9, 1.0, 1.1)]
                outcome.metrics.update({"robust_s_mean": sum(perturbed) / 4, "robust_s_p10": min(perturbed) * 1.03,
                                        "robustness": min(perturbed) * 1.03 / outcome.s, "robust_models": 4.0,
                                        "energy_per_metre": outcome.s / 100.0,
                                        **{f"robust_s_{i}": v for i, v in enumerate(perturbed)}})
            yield outcome


def test_a_pareto_run_serves_its_front_the_figures_and_the_engines_winners(make_service, client_for):
    service, app = make_service(trainer=RobustFormulaTrainer())
    client = client_for(app)
    created = client.post("/api/runs", json=run_spec(select="pareto"))
    assert created.status_code == 201, created.text
    run_id = created.json()["id"]
    run = wait_state(client, run_id)
    assert run["state"] == "succeeded", run["error"]
    assert run["spec"]["select"] == "pareto" and run["spec"]["robustness"] == "default"

    archive = client.get(f"/api/runs/{run_id}/archive").json()
    assert archive["select"] == "pareto"
    records = [CandidateRecord(candidate_id=c["id"], round=c["round"], design_index=c["design_index"],
                               reward_index=c["reward_index"], params=c["params"], state=CandidateState.SUCCEEDED,
                               s=c["s"], metrics=c["metrics"]) for c in archive["candidates"]]
    assert archive["pareto_front"] == [r.candidate_id for r in selection.pareto_front(records)]
    assert archive["pareto_front"]
    for c in archive["candidates"]:
        r = c["robustness"]
        assert r["s_p10"] == c["metrics"]["robust_s_p10"] and len(r["s_perturbed"]) == 4
        assert abs(r["robustness"] - r["s_p10"] / c["s"]) < 1e-9
        assert abs(r["efficiency"] - 100.0 / c["s"]) < 1e-9
    detail = client.get(f"/api/candidates/{archive['candidates'][0]['id']}").json()
    assert detail["robustness"] == archive["candidates"][0]["robustness"]
    for k in (1, 2):  # the stored winner of each round is the Pareto tie-break, not necessarily argmax S
        chosen = selection.pareto_winner([r for r in records if r.round == k])
        assert client.get(f"/api/runs/{run_id}/rounds/{k}").json()["winner_id"] == chosen.candidate_id


def test_a_run_without_the_evaluation_has_no_robustness_fields(make_service, client_for):
    service, app = make_service(trainer=RobustFormulaTrainer())
    client = client_for(app)
    refused = client.post("/api/runs", json=run_spec(select="robust", robustness="off"))
    assert refused.status_code == 422 and "select = robust needs the robustness evaluation" in refused.text
    run_id = client.post("/api/runs", json=run_spec(robustness="off")).json()["id"]
    assert wait_state(client, run_id)["state"] == "succeeded"
    archive = client.get(f"/api/runs/{run_id}/archive").json()
    assert archive["select"] == "s" and all(c["robustness"] is None for c in archive["candidates"])
