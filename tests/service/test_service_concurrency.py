"""Two runs at once: both advance, neither sees the other's steps, candidates or LLM calls."""

from __future__ import annotations

import threading

from service_fakes import FormulaTrainer
from service_helpers import run_spec, wait_for, wait_state


def test_two_runs_advance_concurrently_and_stay_separate(make_service, client_for):
    gate = threading.Event()
    trainer = FormulaTrainer(gate=gate)
    service, app = make_service(trainer=trainer, max_active_runs=2)
    client = client_for(app)
    a = client.post("/api/runs", json=run_spec(task="swimmer", seed=1)).json()["id"]
    b = client.post("/api/runs", json=run_spec(task="hopper", seed=2, designs=3)).json()["id"]

    # Run a holds the trainer (its first candidate waits on the gate) while run b debates up to training.
    wait_for(lambda: trainer.started, what="the first training")
    wait_for(lambda: {r["id"]: r["state"] for r in client.get("/api/runs").json()["items"]} == {a: "running",
                                                                                               b: "running"},
             what="both runs running")
    first = trainer.started[0]
    other = b if first.startswith(a) else a
    wait_for(lambda: client.get(f"/api/runs/{other}").json()["progress"]["phase"] == "training",
             what="the second run to reach training")
    assert sorted(service.executor.status().active_runs) == sorted([a, b])
    gate.set()
    done = {run: wait_state(client, run) for run in (a, b)}
    assert {r["state"] for r in done.values()} == {"succeeded"}
    assert done[a]["progress"]["candidates_done"] == 4 and done[b]["progress"]["candidates_done"] == 6

    for run, task, designs in ((a, "swimmer", 2), (b, "hopper", 3)):
        count = 2 * designs
        archive = client.get(f"/api/runs/{run}/archive").json()
        assert archive["task"] == task and len(archive["candidates"]) == count
        assert all(c["id"].startswith(run + "-") and c["run_id"] == run for c in archive["candidates"])
        assert all(len(c["params"]) == 6 if task == "swimmer" else len(c["params"]) == 10
                   for c in archive["candidates"])
        entries = service.gateway.ledger.entries(run)
        assert {e.run_id for e in entries} == {run}
        # per round: N theses, antitheses, syntheses, critiques and rewards (N_r = 1), and 4 judges
        assert len([e for e in entries if e.attempt == 0]) == 2 * (5 * designs + 4)  # repairs come on top
    assert len(trainer.finished) == len(set(trainer.finished)) == 10


def test_the_active_run_limit_queues_the_rest(make_service, client_for):
    gate = threading.Event()
    trainer = FormulaTrainer(gate=gate)
    _, app = make_service(trainer=trainer, max_active_runs=1)
    client = client_for(app)
    a = client.post("/api/runs", json=run_spec(rounds=1)).json()["id"]
    b = client.post("/api/runs", json=run_spec(rounds=1, seed=5)).json()["id"]
    wait_for(lambda: trainer.started, what="the first training")
    assert client.get(f"/api/runs/{a}").json()["state"] == "running"
    assert client.get(f"/api/runs/{b}").json()["state"] == "queued"
    gate.set()
    assert wait_state(client, a)["state"] == "succeeded" and wait_state(client, b)["state"] == "succeeded"
    b_run = client.get(f"/api/runs/{b}").json()
    a_run = client.get(f"/api/runs/{a}").json()
    assert b_run["started_at"] >= a_run["finished_at"]
