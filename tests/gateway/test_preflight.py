"""The model preflight (services/llm_gateway/preflight.py) against the scripted OpenAI-compatible server:
a missing key, a refused key, an unknown model, an unreachable endpoint, the cached verdict and its TTL;
and the same checks where runs are created (`POST /api/runs`: 422, `d2c run`: exit 1)."""

from __future__ import annotations

import socket
import time

import pytest
from fastapi.testclient import TestClient

from cli.main import main
from services.llm_gateway import GatewaySettings
from services.llm_gateway.preflight import ModelUnusable, Preflight

MODEL = "openai/fake-model"


def _settings(server, **llm) -> GatewaySettings:
    values = {"model": MODEL, "api_base": server.url, "timeout_s": 5.0, **llm}
    return GatewaySettings(llm=values)


class Clock:
    def __init__(self) -> None:
        self.now = 1_000_000.0

    def __call__(self) -> float:
        return self.now


def test_a_missing_key_is_named_without_calling_the_provider(fake_llm, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    check = Preflight(_settings(fake_llm)).check(MODEL)
    assert not check.ok and check.checked == "environment"
    assert check.missing == ["D2C_OPENAI_API_KEY"]
    assert "litellm reports missing OPENAI_API_KEY (set D2C_OPENAI_API_KEY or D2C_LLM__API_KEY)" in check.message
    assert fake_llm.hits == []


def test_a_refused_key_fails_once_and_the_verdict_is_cached(fake_llm, api_key):
    fake_llm.script(fake_llm.error(401, f"Incorrect API key provided: {api_key}"))
    clock = Clock()
    preflight = Preflight(_settings(fake_llm, api_key=api_key), clock=clock)
    with pytest.raises(ModelUnusable) as refused:
        preflight.check_chain(MODEL)
    (check,) = refused.value.checks
    assert (check.ok, check.checked, check.status_code) == (False, "probe", 401)
    assert "the provider refused the key (HTTP 401); check D2C_OPENAI_API_KEY or D2C_LLM__API_KEY" in check.message
    assert api_key not in str(refused.value)  # the server echoed the key: scrubbed
    (hit,) = fake_llm.hits
    assert hit.body["max_tokens"] == 1 and hit.headers["authorization"] == f"Bearer {api_key}"
    again = preflight.check(MODEL)  # within the failure TTL: the cached verdict, no second probe
    assert again.cached and not again.ok and len(fake_llm.hits) == 1
    clock.now += 61  # past the failure TTL (60 s): asked again
    fake_llm.script(fake_llm.ok("OK", completion_tokens=1))
    assert preflight.check(MODEL).ok and len(fake_llm.hits) == 2


def test_a_passed_probe_is_trusted_for_its_ttl_per_key_and_across_processes(fake_llm, api_key, tmp_path):
    clock = Clock()
    path = tmp_path / "preflight.json"
    fake_llm.script(fake_llm.ok("OK", completion_tokens=1))
    first = Preflight(_settings(fake_llm, api_key=api_key), cache_path=path, clock=clock, ttl_s=900).check(MODEL)
    assert first.ok and first.checked == "probe" and not first.cached and len(fake_llm.hits) == 1
    assert api_key not in path.read_text()  # a fingerprint of the key is stored, never the key
    # another process (a new object) with the same file, model, base and key: no probe
    second = Preflight(_settings(fake_llm, api_key=api_key), cache_path=path, clock=clock, ttl_s=900).check(MODEL)
    assert second.ok and second.cached and len(fake_llm.hits) == 1
    # another key is another verdict
    fake_llm.script(fake_llm.error(401, "bad key"))
    other = Preflight(_settings(fake_llm, api_key="sk-other-key-000000"), cache_path=path, clock=clock).check(MODEL)
    assert not other.ok and len(fake_llm.hits) == 2
    clock.now += 901  # the TTL is over: the same key is probed again
    fake_llm.script(fake_llm.ok("OK", completion_tokens=1))
    third = Preflight(_settings(fake_llm, api_key=api_key), cache_path=path, clock=clock, ttl_s=900).check(MODEL)
    assert third.ok and not third.cached and len(fake_llm.hits) == 3


def test_unknown_model_unreachable_endpoint_and_inconclusive_answers(fake_llm, api_key):
    fake_llm.script(fake_llm.error(404, "The model `fake-model` does not exist"))
    gone = Preflight(_settings(fake_llm, api_key=api_key)).check(MODEL)
    assert not gone.ok and "the provider does not know this model (HTTP 404)" in gone.message

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        closed = f"http://127.0.0.1:{s.getsockname()[1]}/v1"
    nowhere = Preflight(GatewaySettings(llm={"api_key": api_key, "api_base": closed, "timeout_s": 5.0})).check(MODEL)
    assert not nowhere.ok and f"cannot reach the endpoint at {closed}" in nowhere.message

    # a server error says nothing against the key or the model: the run may go ahead, warned, and it is not cached
    fake_llm.script(fake_llm.error(500, "overloaded"), fake_llm.ok("OK"))
    preflight = Preflight(_settings(fake_llm, api_key=api_key))
    busy = preflight.check(MODEL)
    assert busy.ok and busy.status_code == 500 and "inconclusive" in busy.warning
    assert preflight.check(MODEL).warning is None and len(fake_llm.hits) == 3


def test_a_fallback_that_answers_lets_the_chain_pass(fake_llm, api_key):
    fake_llm.script(fake_llm.error(401, "bad key"), fake_llm.ok("OK"))
    preflight = Preflight(_settings(fake_llm, api_key=api_key, fallback_models=["openai/other-model"]))
    first, second = preflight.check_chain(MODEL)
    assert (first.ok, second.ok, second.model) == (False, True, "openai/other-model")
    assert [h.model for h in fake_llm.hits] == ["fake-model", "other-model"]


def test_offline_needs_no_check(fake_llm):
    check = Preflight(_settings(fake_llm)).check("offline")
    assert check.ok and check.checked == "offline" and fake_llm.hits == []


# ---- where runs are created ----------------------------------------------------------------------------
@pytest.fixture
def service_on(tmp_path):
    from services.orchestrator.api.app import create_app
    from services.orchestrator.service import OrchestratorService
    from services.orchestrator.settings import OrchestratorSettings

    made = []

    def make(gateway_settings: GatewaySettings):
        settings = OrchestratorSettings(data_dir=tmp_path / f"data-{len(made)}", reward_dry_run=False,
                                        executor_paused=True)
        service = OrchestratorService(settings, gateway_settings=gateway_settings)
        made.append(service)
        return TestClient(create_app(service, start=False), client=("127.0.0.1", 50000))

    yield make
    for service in made:
        service.close()


SPEC = {"task": "swimmer", "rounds": 2, "designs": 2, "rewards": 1, "budget": "smoke", "llm": MODEL, "seed": 0}


def test_post_runs_refuses_a_missing_or_refused_key_with_422_and_creates_nothing(fake_llm, api_key, service_on,
                                                                               monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    client = service_on(_settings(fake_llm))
    response = client.post("/api/runs", json=SPEC)
    assert response.status_code == 422
    (error,) = response.json()["errors"]
    assert (error["field"], error["value"], error["rule"]) == ("llm", MODEL, "unusable_model")
    assert "missing OPENAI_API_KEY (set D2C_OPENAI_API_KEY" in error["message"] and fake_llm.hits == []

    client = service_on(_settings(fake_llm, api_key=api_key))
    fake_llm.script(fake_llm.error(401, "invalid key"))
    started = time.perf_counter()
    response = client.post("/api/runs", json=SPEC)
    assert response.status_code == 422 and time.perf_counter() - started < 10  # one try, no retries
    assert "refused the key (HTTP 401)" in response.json()["errors"][0]["message"] and len(fake_llm.hits) == 1
    assert client.get("/api/runs").json()["total"] == 0


def test_post_runs_accepts_a_working_model_and_shows_the_estimated_cost(fake_llm, api_key, service_on):
    client = service_on(_settings(fake_llm, api_key=api_key))
    fake_llm.script(fake_llm.ok("OK"))
    response = client.post("/api/runs", json=SPEC)
    assert response.status_code == 201, response.text
    estimate = response.json()["llm_estimate"]
    # d2c, 2 designs x 1 reward: 2 theses, antitheses, syntheses, critiques, rewards and 4 judges per round
    assert estimate["requests_per_round"] == [14, 14] and estimate["requests"] == 28
    assert estimate["cost_usd"] is None and "no price for 'openai/fake-model'" in estimate["price_source"]
    reward = next(p for p in estimate["phases"] if p["phase"] == "reward")
    assert (reward["source"], reward["tokens_in_per_request"], reward["requests"]) == ("paper", 5100, 4)
    assert estimate["tokens_in"] == sum(p["requests"] * p["tokens_in_per_request"] for p in estimate["phases"])
    # the second run is created on the cached verdict: no second probe
    assert client.post("/api/runs", json=SPEC).status_code == 201 and len(fake_llm.hits) == 1
    run = client.get(response.headers["location"]).json()
    assert run["llm_estimate"] == estimate


def test_d2c_run_exits_1_naming_the_variable_and_leaves_nothing(fake_llm, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("D2C_OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("D2C_LLM__API_KEY", raising=False)
    monkeypatch.setenv("D2C_LLM__API_BASE", fake_llm.url)
    out = tmp_path / "out"
    code = main(["run", "--task", "swimmer", "--llm", MODEL, "--rounds", "1", "--designs", "1", "--rewards", "1",
                 "--budget", "smoke", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    assert f"d2c run: --llm {MODEL}: model {MODEL!r} cannot be called: litellm reports missing OPENAI_API_KEY " \
           "(set D2C_OPENAI_API_KEY or D2C_LLM__API_KEY)" in err
    assert not out.exists() and fake_llm.hits == []

    monkeypatch.setenv("D2C_OPENAI_API_KEY", "sk-d2c-wrong-key-123456")
    fake_llm.script(fake_llm.error(401, "invalid key"))
    code = main(["run", "--task", "swimmer", "--llm", MODEL, "--rounds", "1", "--designs", "1", "--rewards", "1",
                 "--budget", "smoke", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "refused the key (HTTP 401)" in err and "sk-d2c-wrong-key-123456" not in err
    assert not out.exists() and len(fake_llm.hits) == 1


def test_d2c_experiment_checks_the_model_before_any_search(fake_llm, tmp_path, capsys, monkeypatch):
    for name in ("OPENAI_API_KEY", "D2C_OPENAI_API_KEY", "D2C_LLM__API_KEY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("D2C_LLM__API_BASE", fake_llm.url)
    spec = tmp_path / "e.toml"
    spec.write_text(f'name = "x"\ntasks = ["swimmer"]\nmethods = ["d2c"]\nseeds = [0]\nrounds = 1\ndesigns = 1\n'
                    f'rewards = 1\nbudget = "smoke"\nrepeats = 1\nllm = "{MODEL}"\n')
    out = tmp_path / "out"
    code = main(["experiment", "run", str(spec), "--out", str(out), "--no-dry-run"])
    err = capsys.readouterr().err
    assert code == 1 and f"d2c experiment: llm {MODEL}: model {MODEL!r} cannot be called: litellm reports missing " \
                         "OPENAI_API_KEY (set D2C_OPENAI_API_KEY" in err and "Traceback" not in err
    assert not out.exists() and fake_llm.hits == []


def test_the_estimate_line_of_a_hosted_and_an_offline_model(litellm_loaded):
    from services.orchestrator.engine.spec import RunSpec
    from services.orchestrator.llm_budget import estimate

    hosted = estimate(RunSpec(task="ant", llm="openai/gpt-4o", rounds=5))
    assert hosted.requests_per_round == [36] * 5 and hosted.tokens_in == 5 * 142_400
    assert hosted.cost_usd is not None and hosted.cost_usd > 0
    assert hosted.line().startswith("LLM estimate: 36 requests per round × 5 rounds = 180 requests, ≈ 712k tokens "
                                    f"in / 91k out, ≈ ${hosted.cost_usd:,.2f} (litellm's cost table for openai/gpt-4o)")
    # the ledger's history replaces the paper's figure of a phase it has calls of
    seen = estimate(RunSpec(task="ant", llm="openai/gpt-4o", rounds=1), {"reward": (1000.0, 200.0, 7)})
    reward = next(p for p in seen.phases if p.phase == "reward")
    assert (reward.source, reward.history_calls, reward.tokens_in_per_request) == ("ledger", 7, 1000.0)
    assert "from this database's ledger and the paper's per-round figures" in seen.line()
    offline = estimate(RunSpec(task="ant", method="eureka", rounds=2, designs=2, rewards=3))
    assert offline.line() == "LLM estimate: 6 requests per round × 2 rounds = 12 requests to the offline agents, " \
                             "no cost (offline agents)"
    assert estimate(RunSpec(task="ant", method="bo")).line() == "LLM: no requests (offline)"
