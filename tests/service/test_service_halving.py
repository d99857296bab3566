"""Successive halving through the service (POST /api/runs with "schedule": "halving"), on SQLite and
PostgreSQL: rung outcomes stored, stopped candidates kept apart from full-budget rankings, events."""

from __future__ import annotations

from service_helpers import run_spec, wait_state

from services.trainer_worker.hyperparams import Budget, resolve


def test_a_halving_run_trains_the_top_half_to_the_full_budget(make_service, client_for):
    service, app = make_service()
    client = client_for(app)
    body = run_spec(rounds=1, designs=2, rewards=2, schedule="halving", halving_eta=2, halving_rungs=1)
    created = client.post("/api/runs", json=body)
    assert created.status_code == 201, created.text
    run_id = created.json()["id"]
    run = wait_state(client, run_id)
    assert run["state"] == "succeeded", run["error"]
    assert run["spec"]["schedule"] == "halving" and run["spec"]["halving_eta"] == 2

    total = resolve("swimmer", Budget(profile="smoke")).num_timesteps
    trainer = service.trainer._trainer
    assert [j.stop_at_steps for j in trainer.jobs] == [total // 2] * 4 + [None] * 2
    candidates = client.get(f"/api/runs/{run_id}/archive").json()["candidates"]
    full = [c for c in candidates if c["s"] is not None]
    stopped = [c for c in candidates if c["s"] is None]
    assert len(full) == 2 and len(stopped) == 2 and {c["state"] for c in candidates} == {"succeeded"}
    assert run["best"]["candidate_id"] in {c["id"] for c in full}
    for c in stopped:
        metrics = client.get(f"/api/candidates/{c['id']}").json()["metrics"]
        assert metrics["halving_stopped_rung"] == 0 and metrics["train_env_steps"] == total // 2
        assert metrics["halving_s_rung"] < min(f["s"] for f in full)
    events = client.get(f"/api/runs/{run_id}/events").json()["events"]
    rungs = [e["data"] for e in events if e["kind"] == "rung"]
    assert [(r["rung"], r["steps"], r["trained"], len(r["continue"])) for r in rungs] == [(0, total // 2, 4, 2)]


def test_a_bad_schedule_is_refused_naming_the_field(make_service, client_for):
    _, app = make_service(start=False)
    client = client_for(app)
    answer = client.post("/api/runs", json=run_spec(schedule="sometimes"))
    assert answer.status_code == 422 and "schedule" in answer.text
    answer = client.post("/api/runs", json=run_spec(schedule="halving", halving_eta=1))
    assert answer.status_code == 422 and "halving_eta" in answer.text
