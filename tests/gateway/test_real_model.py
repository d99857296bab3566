"""The real-model path, end to end (slow tier): SmolLM2-135M-Instruct served by llama-cpp-python on this
machine, reached through litellm's real client. Whatever this small model writes, the gateway answers
or accounts for every request, and a `d2c run` completes with every invalid answer repaired or replaced
by the engine's documented fallback, as its ledger and run report say per role."""

from __future__ import annotations

import subprocess
import sys

import pytest
from pydantic import BaseModel

from cli.llm_local import figures, run_environment
from services.llm_gateway import Gateway, GatewaySettings, InMemoryLedger, LLMRequest, OutputSpec
from services.llm_gateway.ledger import summarize
from services.llm_gateway.providers import resolve_route

pytestmark = pytest.mark.slow


class Pair(BaseModel):
    width: float
    height: float


def test_the_gateway_answers_or_accounts_for_every_request_of_a_real_model(real_model_server, tmp_path):
    settings = GatewaySettings(llm={"model": real_model_server.model, "api_base": real_model_server.api_base,
                                    "api_key": "local-no-key", "max_tokens": 64, "cache_mode": "off",
                                    "cache_path": str(tmp_path / "cache.sqlite")})
    gateway = Gateway(settings, ledger=InMemoryLedger())
    request = LLMRequest(role="design", run_id="real", messages=[
        {"role": "user", "content": 'Answer only with JSON like {"width": 1.5, "height": 0.2} for a small box.'}],
        output=OutputSpec.for_json(Pair), max_repairs=1)
    results = gateway.complete_many([request, request.model_copy(update={"sample": 1})])
    route = resolve_route(real_model_server.model, settings)
    assert gateway.endpoints.limit(route) == 1  # llama-cpp-python reports no slots: one call at a time
    for result in results:
        assert result.ok or result.errors  # a valid Pair, or the errors of its last attempt
        assert result.ok == isinstance(result.value, Pair)
    totals = summarize(gateway.ledger.entries())["real"].total
    assert totals.requests == 2 == totals.valid_first + totals.valid_after_repair + totals.invalid_final
    assert totals.failed_tries == 0 and totals.tokens_in > 0 and totals.tokens_out > 0


def test_a_d2c_run_against_the_real_model_completes_and_reports_per_role(real_model_server, tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "cli.main", "run", "--task", "swimmer", "--rounds", "1", "--designs", "1",
               "--rewards", "1", "--budget", "smoke", "--seed", "0", "--llm", real_model_server.model,
               "--robustness", "off",  # this test is about the model's answers; one compile less
               "--out", str(out)]
    env = run_environment(real_model_server, max_tokens=256, timeout_s=120.0)
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, done.stderr[-3000:]

    from services.orchestrator.reports.run_data import load_run, open_source

    source = open_source(out / "d2c.sqlite")
    try:
        (run_id,) = source.run_ids()
        data = load_run(source, run_id)
    finally:
        source.close()
    assert data.state == "succeeded"
    totals = summarize(data.ledger)[run_id]
    roles = {c.debate_role: c for c in totals.components}
    assert {"thesis", "critique", "reward"} <= set(roles)  # antithesis and synthesis only for a valid thesis
    for role in totals.components:  # every request was valid at once, repaired, or replaced: none unaccounted
        assert role.requests == role.valid_first + role.valid_after_repair + role.invalid_final, role
    assert all(e.offline is False and e.provider == "openai" for e in data.ledger)
    stats = data.outcome.reliability
    assert stats.candidates == 1  # one design x one reward: the fallbacks keep the round training

    def replaced(role: str) -> bool:
        return role in roles and roles[role].invalid_final == roles[role].requests

    # The fallbacks the engine took are the ones the ledger's replaced answers call for.
    assert stats.design_fallbacks == int(replaced("thesis") or replaced("synthesis"))
    assert stats.reward_fallbacks == int(replaced("reward"))
    (candidate,) = data.outcome.archive
    assert bool(candidate.fallback) == bool(stats.design_fallbacks or stats.reward_fallbacks)

    table, reports = figures(out / "d2c.sqlite", [run_id], tmp_path / "report")
    assert "| thesis |" in table and "| reward |" in table and "| Total |" in table
    assert "LLM answers per role" in reports[0].read_text()
