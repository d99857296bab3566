"""Keys reach the provider and nothing else: no log, ledger, cache file, error, or os.environ."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys

import pytest

from services.llm_gateway import Gateway, GatewaySettings, LLMRequest, ProviderUnavailableError, SQLiteLedger


def test_key_is_sent_but_never_logged_stored_or_exported(fake_llm, make_settings, api_key, tmp_path, caplog,
                                                         capfd):
    caplog.set_level(logging.DEBUG)  # every logger, litellm's and the OpenAI SDK's included
    fake_llm.script(
        fake_llm.error(429, f"rate limited for key {api_key}", headers={"Retry-After": "0.05"}),
        fake_llm.ok(f"echo of {api_key[:6]} is fine"),
        fake_llm.error(401, f"Incorrect API key provided: {api_key}"),  # providers echo keys in errors
    )
    ledger = SQLiteLedger(tmp_path / "ledger.sqlite")
    gateway = Gateway(make_settings(ledger_path=str(tmp_path / "ledger.sqlite")), ledger=ledger)
    assert gateway.complete(LLMRequest(role="critique", messages=[{"role": "user", "content": "a"}])).ok
    with pytest.raises(ProviderUnavailableError) as caught:
        gateway.complete(LLMRequest(role="judge", messages=[{"role": "user", "content": "b"}]))
    gateway.close()

    # the key was sent ...
    assert [h.headers["authorization"] for h in fake_llm.hits] == [f"Bearer {api_key}"] * 3
    # ... and appears nowhere else
    assert "***" in str(caught.value) and api_key not in str(caught.value)
    assert caplog.records, "the test must have captured log records to mean anything"
    assert api_key not in caplog.text
    assert all(api_key not in record.getMessage() for record in caplog.records)
    out, err = capfd.readouterr()
    assert api_key not in out and api_key not in err
    entries = SQLiteLedger(tmp_path / "ledger.sqlite").entries()
    assert len(entries) == 3
    assert api_key not in json.dumps([e.model_dump(mode="json") for e in entries])
    assert "***" in (entries[-1].error or "")
    for path in tmp_path.glob("*.sqlite*"):
        assert api_key.encode() not in path.read_bytes(), path
    assert all(api_key not in value for value in os.environ.values())
    assert api_key not in repr(gateway.settings) and api_key not in str(gateway.settings.model_dump())


def test_a_child_process_started_after_calls_cannot_see_the_key(fake_llm, make_gateway, api_key):
    """Trainers are started later and inherit os.environ: the key must not be there."""
    fake_llm.script(fake_llm.ok("fine"))
    gateway = make_gateway()
    assert gateway.complete(LLMRequest(role="critique", messages=[{"role": "user", "content": "a"}])).ok
    probe = "import os, sys; print(any(sys.argv[1] in v for v in os.environ.values()))"
    child = subprocess.run([sys.executable, "-c", probe, api_key], capture_output=True, text=True, check=True)
    assert child.stdout.strip() == "False"


def test_keys_from_environment_stay_secret(monkeypatch):
    monkeypatch.setenv("D2C_OPENAI_API_KEY", "sk-env-openai-123456")
    monkeypatch.setenv("D2C_LLM__PROVIDERS__DEEPSEEK__API_KEY", "sk-env-deepseek-654321")
    settings = GatewaySettings()
    text = repr(settings) + str(settings) + settings.model_dump_json()
    assert "sk-env-openai-123456" not in text and "sk-env-deepseek-654321" not in text
    assert sorted(settings.secret_values()) == ["sk-env-deepseek-654321", "sk-env-openai-123456"]
