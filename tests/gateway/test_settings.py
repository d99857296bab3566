"""Settings from D2C_* variables, provider routing and credential precedence."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from services.llm_gateway import CacheMode, GatewayConfigError, GatewaySettings
from services.llm_gateway.providers import provider_of, resolve_route


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch):
    import os

    for name in list(os.environ):
        if name.upper().startswith("D2C_"):
            monkeypatch.delenv(name)


def test_defaults_need_no_key_and_no_network():
    settings = GatewaySettings()
    assert settings.llm.model == "offline"
    assert settings.llm.cache_mode is CacheMode.READ_WRITE
    assert settings.llm.repair_attempts == 2
    assert settings.secret_values() == []


def test_environment_variables_fill_nested_settings(monkeypatch):
    monkeypatch.setenv("D2C_LLM__MODEL", "anthropic/claude-sonnet-4-5")
    monkeypatch.setenv("D2C_LLM__FALLBACK_MODELS", '["openai/gpt-5.2", "offline"]')
    monkeypatch.setenv("D2C_LLM__TIMEOUT_S", "45")
    monkeypatch.setenv("D2C_LLM__RETRY__MAX_RETRIES", "7")
    monkeypatch.setenv("D2C_LLM__RETRY__BASE_DELAY_S", "0.5")
    monkeypatch.setenv("D2C_LLM__CACHE_MODE", "cache_only")
    monkeypatch.setenv("D2C_LLM__CACHE_PATH", "/tmp/d2c-cache.sqlite")
    monkeypatch.setenv("D2C_LLM__PROVIDERS__OLLAMA_CHAT__API_BASE", "http://127.0.0.1:11434")
    monkeypatch.setenv("D2C_LLM__PROVIDERS__ANTHROPIC__MAX_CONCURRENCY", "2")
    monkeypatch.setenv("D2C_ANTHROPIC_API_KEY", "sk-ant-secret")
    settings = GatewaySettings()
    llm = settings.llm
    assert llm.model == "anthropic/claude-sonnet-4-5"
    assert llm.fallback_models == ["openai/gpt-5.2", "offline"]
    assert (llm.timeout_s, llm.retry.max_retries, llm.retry.base_delay_s) == (45.0, 7, 0.5)
    assert llm.cache_mode is CacheMode.CACHE_ONLY and llm.cache_path == Path("/tmp/d2c-cache.sqlite")
    assert llm.providers["ollama_chat"].api_base == "http://127.0.0.1:11434"
    route = resolve_route(llm.model, settings)
    assert route.provider == "anthropic" and route.max_concurrency == 2
    assert route.api_key is not None and route.api_key.get_secret_value() == "sk-ant-secret"


def test_credential_precedence_provider_then_shorthand_then_generic():
    settings = GatewaySettings(
        llm={"api_key": "generic", "api_base": "http://generic/v1",
             "providers": {"OpenAI": {"api_key": "specific"}}},
        openai_api_key="shorthand", gemini_api_key="gemini-key",
    )
    openai_route = resolve_route("openai/gpt-5.2", settings)
    assert openai_route.api_key.get_secret_value() == "specific"  # type: ignore[union-attr]
    assert openai_route.api_base == "http://generic/v1"
    assert resolve_route("gemini/gemini-2.5-pro", settings).api_key.get_secret_value() == "gemini-key"  # type: ignore[union-attr]
    assert resolve_route("hosted_vllm/qwen", settings).api_key.get_secret_value() == "generic"  # type: ignore[union-attr]
    assert resolve_route("gpt-5.2", settings).provider == "openai"
    assert resolve_route("claude-sonnet-4-5", settings).provider == "anthropic"


def test_azure_needs_endpoint_and_version():
    with pytest.raises(GatewayConfigError, match="D2C_AZURE_API_BASE"):
        resolve_route("azure/my-deployment", GatewaySettings(azure_api_key="k"))
    with pytest.raises(GatewayConfigError, match="D2C_AZURE_API_VERSION"):
        resolve_route("azure/my-deployment", GatewaySettings(azure_api_key="k", azure_api_base="https://r.azure.com"))
    route = resolve_route("azure/my-deployment", GatewaySettings(
        azure_api_key="k", azure_api_base="https://r.openai.azure.com", azure_api_version="2024-10-21"))
    assert (route.api_base, route.api_version) == ("https://r.openai.azure.com", "2024-10-21")


def test_provider_names():
    assert provider_of("offline") == "offline"
    assert provider_of("ollama_chat/llama3.1") == "ollama_chat"
    assert provider_of("openai/fake-model") == "openai"
    with pytest.raises(GatewayConfigError, match="cannot tell the provider of model 'llama3'"):
        provider_of("llama3")


@pytest.mark.parametrize(("name", "value", "fragment"), [
    ("D2C_LLM__TIMEOUT_S", "-1", "timeout_s"),
    ("D2C_LLM__RETRY__JITTER", "1.5", "jitter"),
    ("D2C_LLM__CACHE_MODE", "sometimes", "cache_mode"),
    ("D2C_LLM__MAX_CONCURRENCY", "0", "max_concurrency"),
])
def test_invalid_values_name_the_setting(monkeypatch, name, value, fragment):
    monkeypatch.setenv(name, value)
    with pytest.raises(ValidationError, match=fragment):
        GatewaySettings()


def test_retry_delays_must_be_ordered():
    with pytest.raises(ValidationError, match="max_delay_s=0.5 must be >= base_delay_s=2.0"):
        GatewaySettings(llm={"retry": {"base_delay_s": 2.0, "max_delay_s": 0.5}})
