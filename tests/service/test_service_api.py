"""The REST API's behaviour over a real service (database, gateway, executor) with a formula trainer."""

from __future__ import annotations

import threading
import xml.etree.ElementTree as ET

import pytest
from service_fakes import FormulaTrainer
from service_helpers import run_spec, wait_for, wait_state


def test_a_run_submitted_over_the_api_advances_to_succeeded_with_every_resource(make_service, client_for):
    service, app = make_service()
    client = client_for(app)
    created = client.post("/api/runs", json=run_spec())
    assert created.status_code == 201, created.text
    run_id = created.json()["id"]
    assert created.headers["Location"] == f"/api/runs/{run_id}" and created.json()["state"] == "queued"
    run = wait_state(client, run_id)
    assert run["state"] == "succeeded", run["error"]
    assert run["progress"] == {"round": 2, "rounds": 2, "phase": "done", "candidates_done": 4,
                               "candidates_failed": 0, "candidate_budget": 4, "fraction": 1.0}
    assert run["spec"]["task"] == "swimmer" and run["executions"] == 1
    assert run["physics"] == run["spec"]["physics"] == "reference"  # the default profile, recorded

    archive = client.get(f"/api/runs/{run_id}/archive").json()
    scores = [c["s"] for c in archive["candidates"]]
    assert len(scores) == 4 and scores == sorted(scores, reverse=True)
    assert {c["state"] for c in archive["candidates"]} == {"succeeded"}
    assert archive["best_candidate_id"] == run["best"]["candidate_id"] == archive["candidates"][0]["id"]
    assert run["best"]["s"] == scores[0] and archive["parameter_names"] == ["p1", "p2", "p3", "p4", "p5", "p6"]
    per_round = run["best_per_round"]
    assert [r["round"] for r in per_round] == [1, 2]
    assert per_round[1]["best_so_far"] == max(per_round[0]["best_s"], per_round[1]["best_s"]) == scores[0]
    for r in per_round:  # the round's two candidates went to the service's one trainer as one batch
        training = r["training"]
        assert training["candidates"] == 2 and training["training_s"] >= 0 and training["compiles"] is None
        assert training["workers"] == [{"worker": "local-0", "candidates": 2, "program_calls": 1, "batch_widths": [],
                                        "compiles": None}]

    entries = service.gateway.ledger.entries(run_id)
    usage = run["llm_usage"]
    assert usage["calls"] == len(entries) == 28 and usage["cache_hits"] == 0
    assert usage["tokens_in"] == sum(e.tokens_in for e in entries) > 0
    assert usage["tokens_out"] == sum(e.tokens_out for e in entries) > 0 and usage["cost_usd"] == 0.0

    round1 = client.get(f"/api/runs/{run_id}/rounds/1").json()
    assert [d["index"] for d in round1["theses"]] == [0, 1] and len(round1["syntheses"]) == 2
    assert all(d["critique"].startswith("[offline]") for d in round1["theses"] + round1["syntheses"])
    assert [j["persona"] for j in round1["judges"]] == ["speed", "stability", "efficiency", "novelty"]
    assert round1["winner_id"] == per_round[0]["winner_id"] and round1["phase"] == "done"
    assert all(r["valid"] and "def compute_reward" in r["source_code"] for r in round1["rewards"])
    assert {c["round"] for c in round1["candidates"]} == {1}

    best_id = run["best"]["candidate_id"]
    detail = client.get(f"/api/candidates/{best_id}").json()
    assert ET.fromstring(detail["xml"]).tag == "mujoco"
    assert detail["design"] == dict(zip(detail["parameter_names"], detail["params"], strict=True))
    assert "def compute_reward" in detail["reward_code"] and detail["s"] == scores[0]
    assert detail["validation"]["design"] == {"valid": True, "issues": [], "attempts": detail["validation"]["design"]
                                              ["attempts"], "errors": detail["validation"]["design"]["errors"]}
    check = detail["validation"]["reward"]["check"]
    assert check["ok"] is True and check["task"] == "swimmer" and check["stage"] == "static"
    assert [p["steps"] for p in detail["curve"]] == [0, 512, 1024, 1536]
    assert {a["name"] for a in detail["artifacts"]} == {"curve.json", "result.json"}
    assert detail["metrics"]["forward_velocity"] == pytest.approx(scores[0] / 1000)
    download = client.get(f"/api/candidates/{best_id}/artifacts/result.json")
    assert download.status_code == 200 and download.json() == {"candidate_id": best_id, "s": scores[0]}


def test_polled_resources_answer_304_until_something_changes(make_service, client_for):
    gate = threading.Event()
    trainer = FormulaTrainer(gate=gate)
    service, app = make_service(trainer=trainer)
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec(rounds=1)).json()["id"]
    wait_for(lambda: trainer.started, what="the first training")
    paths = [f"/api/runs/{run_id}", f"/api/runs/{run_id}/archive", f"/api/runs/{run_id}/rounds/1", "/api/runs",
             "/api/workers"]
    tags = {}
    for path in paths:
        first = client.get(path)
        tags[path] = first.headers["ETag"]
        again = client.get(path, headers={"If-None-Match": tags[path]})
        assert again.status_code == 304 and again.content == b"" and again.headers["ETag"] == tags[path], path
    candidate = client.get(f"/api/runs/{run_id}/archive").json()["candidates"][0]["id"]
    ctag = client.get(f"/api/candidates/{candidate}").headers["ETag"]
    assert client.get(f"/api/candidates/{candidate}", headers={"If-None-Match": ctag}).status_code == 304
    gate.set()
    wait_state(client, run_id)
    for path in paths[:4]:
        changed = client.get(path, headers={"If-None-Match": tags[path]})
        assert changed.status_code == 200 and changed.headers["ETag"] != tags[path], path
    assert client.get(f"/api/candidates/{candidate}", headers={"If-None-Match": ctag}).status_code == 200
    assert client.get(paths[0], headers={"If-None-Match": '"nope", *'}).status_code == 304


@pytest.mark.parametrize("body, field, rule", [
    ({"rounds": 0}, "rounds", "greater_than_equal"),
    ({"task": "octopus"}, "task", "literal_error"),
    ({"budget": "huge"}, "budget", "literal_error"),
    ({"physics": "slow"}, "physics", "literal_error"),
    ({"method": "magic"}, "method", "enum"),
    ({"llm": "not a model"}, "llm", "string_pattern_mismatch"),
    ({"seed": -1}, "seed", "greater_than_equal"),
    ({"colour": "red"}, "colour", "extra_forbidden"),
])
def test_invalid_submissions_are_refused_naming_the_field_value_and_rule(make_service, client_for, body, field,
                                                                       rule):
    _, app = make_service(executor_paused=True)
    client = client_for(app)
    response = client.post("/api/runs", json=run_spec(**body))
    assert response.status_code == 422
    error = response.json()
    assert error["errors"][0]["field"] == field and error["errors"][0]["rule"] == rule
    assert error["errors"][0]["value"] == next(iter(body.values()))
    assert field in error["message"] and rule in error["message"]
    assert client.get("/api/runs").json()["total"] == 0


def test_a_missing_field_and_bad_query_and_path_values_are_named(make_service, client_for):
    _, app = make_service(executor_paused=True)
    client = client_for(app)
    missing = client.post("/api/runs", json={"rounds": 1}).json()
    assert missing["errors"][0] == {"field": "task", "value": None, "rule": "missing", "message": "task: Field required"}
    limit = client.get("/api/runs?limit=0").json()["errors"][0]
    assert (limit["field"], limit["value"], limit["rule"]) == ("query.limit", "0", "greater_than_equal")
    path = client.get("/api/runs/bad%20id").json()["errors"][0]
    assert (path["field"], path["rule"]) == ("path.run_id", "string_pattern_mismatch")
    not_json = client.post("/api/runs", content=b"{", headers={"Content-Type": "application/json"})
    assert not_json.status_code == 422 and not_json.json()["errors"][0]["rule"] == "json_invalid"


def test_unknown_things_are_404_with_a_message(make_service, client_for):
    _, app = make_service(executor_paused=True)
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec()).json()["id"]
    cases = {"/api/runs/run-nope": "no run with id 'run-nope'",
             f"/api/runs/{run_id}/rounds/3": f"run '{run_id}' has no round 3; its rounds so far: none yet",
             "/api/candidates/nope-r1-d0-w0": "no candidate with id 'nope-r1-d0-w0'",
             "/api/nothing-here": "no such path: /api/nothing-here"}
    for path, message in cases.items():
        response = client.get(path)
        assert response.status_code == 404 and response.json()["message"] == message, path


def test_listing_filters_and_paginates_newest_first(make_service, client_for):
    service, app = make_service(executor_paused=True)
    client = client_for(app)
    ids = [client.post("/api/runs", json=run_spec(task=t, seed=i)).json()["id"]
           for i, t in enumerate(["swimmer", "hopper", "swimmer", "ant", "swimmer"])]
    client.post(f"/api/runs/{ids[0]}/cancel")
    page = client.get("/api/runs?limit=2&offset=1").json()
    assert page["total"] == 5 and [r["id"] for r in page["items"]] == ids[::-1][1:3]
    swimmers = client.get("/api/runs?task=swimmer").json()
    assert swimmers["total"] == 3 and {r["task"] for r in swimmers["items"]} == {"swimmer"}
    queued = client.get("/api/runs?state=queued&state=running").json()
    assert queued["total"] == 4 and ids[0] not in [r["id"] for r in queued["items"]]
    cancelled = client.get("/api/runs?state=cancelled").json()
    assert [r["id"] for r in cancelled["items"]] == [ids[0]]
    assert client.get("/api/runs?state=exploded").status_code == 422


def test_cancel_and_resume_follow_the_life_cycle(make_service, client_for):
    gate = threading.Event()
    trainer = FormulaTrainer(gate=gate)
    service, app = make_service(trainer=trainer)
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec()).json()["id"]
    wait_for(lambda: trainer.started, what="the first training")
    cancelling = client.post(f"/api/runs/{run_id}/cancel")
    assert cancelling.status_code == 202 and cancelling.json()["state"] == "cancelling"
    gate.set()
    cancelled = wait_state(client, run_id)
    assert cancelled["state"] == "cancelled" and cancelled["progress"]["candidates_done"] == 1
    conflict = client.post(f"/api/runs/{run_id}/cancel")
    assert conflict.status_code == 409 and "is cancelled; it cannot become cancelled" in conflict.json()["message"]
    archive = client.get(f"/api/runs/{run_id}/archive").json()["candidates"]
    assert sorted(c["state"] for c in archive) == ["pending", "succeeded"]
    resumed = client.post(f"/api/runs/{run_id}/resume")
    assert resumed.status_code == 202 and resumed.json()["state"] == "queued"
    done = wait_state(client, run_id)
    assert done["state"] == "succeeded" and done["executions"] == 2 and done["progress"]["candidates_done"] == 4
    assert sorted(trainer.finished) == sorted(set(trainer.finished))  # no candidate trained twice
    assert len(trainer.finished) == 4
    again = client.post(f"/api/runs/{run_id}/resume")
    assert again.status_code == 409 and "is succeeded; it cannot become queued" in again.json()["message"]
    fresh = [e for e in service.gateway.ledger.entries(run_id) if not e.cache_hit]
    assert len(fresh) == 28  # the resumed run asked nothing twice


def test_a_queued_run_cancels_at_once_and_events_tell_the_story(make_service, client_for):
    _, app = make_service(executor_paused=True)
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec()).json()["id"]
    response = client.post(f"/api/runs/{run_id}/cancel")
    assert response.json()["state"] == "cancelled" and response.json()["finished_at"] is not None
    events = client.get(f"/api/runs/{run_id}/events").json()
    assert [(e["kind"], e["data"].get("state")) for e in events["events"]] == [
        ("state", "queued"), ("llm_estimate", None), ("state", "cancelled")]
    assert events["events"][1]["data"]["requests_per_round"] == [14, 14]  # 2 designs x 1 reward, 4 judges
    later = client.get(f"/api/runs/{run_id}/events?after={events['next_after']}").json()
    assert later["events"] == [] and later["next_after"] == events["next_after"]


def test_a_run_whose_engine_fails_ends_failed_with_the_error(make_service, client_for):
    class Exploding:
        def train(self, jobs):
            raise RuntimeError("the cluster caught fire")
            yield  # pragma: no cover

    _, app = make_service(trainer=Exploding())
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec(rounds=1)).json()["id"]
    run = wait_state(client, run_id)
    assert run["state"] == "failed" and run["error"] == "RuntimeError: the cluster caught fire"


def test_workers_show_what_is_training_and_healthz_answers(make_service, client_for):
    gate = threading.Event()
    _, app = make_service(trainer=FormulaTrainer(gate=gate))
    client = client_for(app)
    assert client.get("/healthz").json() == {"status": "ok", "database": "ok", "executor": "running",
                                             "version": client.get("/healthz").json()["version"]}
    run_id = client.post("/api/runs", json=run_spec(rounds=1)).json()["id"]

    def busy():
        workers = client.get("/api/workers").json()
        return workers if workers["workers"][0]["busy"] else None

    workers = wait_for(busy, what="a busy worker")
    worker = workers["workers"][0]
    assert worker["run_id"] == run_id and worker["candidate_id"] == f"{run_id}-r1-d0-w0"
    assert workers["mode"] == "custom" and workers["executor"]["active_runs"] == [run_id]
    gate.set()
    wait_state(client, run_id)
    assert client.get("/api/workers").json()["workers"][0]["busy"] is False


def test_design_pictures_are_rendered_once_and_cached_on_disk(make_service, client_for):
    service, app = make_service()
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec(rounds=1, designs=1)).json()["id"]
    wait_state(client, run_id)
    candidate = client.get(f"/api/runs/{run_id}/archive").json()["candidates"][0]
    picture = client.get(candidate["picture_url"])
    assert picture.status_code == 200 and picture.headers["content-type"] == "image/png"
    assert picture.content[:8] == b"\x89PNG\r\n\x1a\n"
    cached = list((service.data_dir / "pictures").glob("*.png"))
    assert len(cached) == 1
    assert client.get(candidate["picture_url"], headers={"If-None-Match": picture.headers["ETag"]}).status_code == 304
    thesis = client.get(f"/api/runs/{run_id}/rounds/1").json()["theses"][0]["picture_url"]
    assert client.get(thesis).content[:4] == b"\x89PNG"
    assert len(list((service.data_dir / "pictures").glob("*.png"))) == 2


def test_dashboard_is_served_with_vendored_assets_only(make_service, client_for):
    from services.orchestrator.api.app import DASHBOARD_DIR

    _, app = make_service(executor_paused=True)
    client = client_for(app)
    index = client.get("/")
    assert index.status_code == 200 and "/static/app.js" in index.text
    for name in ("app.js", "style.css"):
        assert client.get(f"/static/{name}").status_code == 200
    for path in DASHBOARD_DIR.iterdir():
        text = path.read_text().replace("http://www.w3.org/2000/svg", "")  # a namespace name, never fetched
        assert "http://" not in text and "https://" not in text and "//cdn" not in text, path.name


@pytest.mark.parametrize("method, candidates", [("default", 1), ("eureka", 2), ("single_agent", 2),
                                                ("thesis_only", 2), ("zero_shot", 2), ("no_judges", 2)])
def test_every_method_runs_through_the_service(make_service, client_for, method, candidates):
    _, app = make_service()
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec(method=method, rounds=1, rewards=1)).json()["id"]
    run = wait_state(client, run_id)
    assert run["state"] == "succeeded", run["error"]
    assert run["progress"]["candidates_done"] == run["progress"]["candidate_budget"] == candidates
    archive = client.get(f"/api/runs/{run_id}/archive").json()["candidates"]
    assert len(archive) == candidates and archive[0]["id"] == run["best"]["candidate_id"]
    assert client.get(archive[0]["url"]).status_code == 200
    judges = client.get(f"/api/runs/{run_id}/rounds/1").json()["judges"]
    assert len(judges) == (4 if method == "thesis_only" else 0)  # judges critique in d2c and thesis-only only


def test_a_model_the_gateway_cannot_route_is_refused_at_submission(make_service, client_for):
    _, app = make_service(executor_paused=True)
    client = client_for(app)
    response = client.post("/api/runs", json=run_spec(llm="azure/my-deployment"))
    assert response.status_code == 422
    error = response.json()["errors"][0]
    assert (error["field"], error["value"], error["rule"]) == ("llm", "azure/my-deployment", "unusable_model")
    assert "D2C_AZURE_API_BASE" in error["message"] or "api_base" in error["message"].lower()
    bare = client.post("/api/runs", json=run_spec(llm="mystery-model")).json()["errors"][0]
    assert bare["rule"] == "string_pattern_mismatch" and bare["value"] == "mystery-model"
    assert client.get("/api/runs").json()["total"] == 0


def test_a_shutdown_puts_the_running_run_back_in_the_queue_and_the_next_service_finishes_it(make_service,
                                                                                          client_for, tmp_path):
    gate = threading.Event()
    trainer = FormulaTrainer(gate=gate)
    first, app = make_service(trainer=trainer, data_dir=tmp_path / "shared-data")
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec()).json()["id"]
    wait_for(lambda: trainer.started, what="the first training")
    stopper = threading.Thread(target=first.executor.stop, kwargs={"grace_s": 20})
    stopper.start()
    gate.set()  # the candidate in the trainer finishes, then the engine stops at the next step boundary
    stopper.join()
    paused = client.get(f"/api/runs/{run_id}").json()
    assert paused["state"] == "queued" and paused["progress"]["candidates_done"] == 1
    assert [e["data"] for e in client.get(f"/api/runs/{run_id}/events").json()["events"]
            if e["kind"] == "state"][-1]["state"] == "queued"

    second_trainer = FormulaTrainer()
    second, app2 = make_service(trainer=second_trainer, data_dir=tmp_path / "shared-data",
                                database_url=first.settings.resolved_database_url)
    client2 = client_for(app2)
    done = wait_state(client2, run_id)
    assert done["state"] == "succeeded" and done["executions"] == 2
    assert trainer.finished == [f"{run_id}-r1-d0-w0"] and len(second_trainer.finished) == 3
    assert f"{run_id}-r1-d0-w0" not in second_trainer.finished
