"""Gateway configuration: one pydantic-settings object read from ``D2C_*`` environment variables.

Keys are ``SecretStr``: they are read from the environment (or passed in by code), kept in this object
only, and handed to litellm per call. Nothing here ever writes to ``os.environ``. The variable names are
listed in docs/configuration.md.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

OFFLINE_MODEL = "offline"
# In-flight calls per hosted endpoint when D2C_LLM__MAX_CONCURRENCY is unset (loopback endpoints: see endpoints.py).
HOSTED_MAX_CONCURRENCY = 4


class CacheMode(StrEnum):
    READ_WRITE = "read_write"  # look up first, call the provider on a miss, store the answer
    CACHE_ONLY = "cache_only"  # replay: never call a provider, a miss raises CacheMissError
    OFF = "off"  # neither read nor write


class ProviderConfig(BaseModel):
    """Settings of one litellm provider (the part of the model string before the first '/')."""

    model_config = ConfigDict(extra="forbid")

    api_key: SecretStr | None = None
    api_base: str | None = None
    api_version: str | None = None
    max_concurrency: int | None = Field(default=None, ge=1)


class RetrySettings(BaseModel):
    """Exponential backoff with jitter; the gateway's only retry layer (litellm's are turned off)."""

    model_config = ConfigDict(extra="forbid")

    max_retries: int = Field(default=4, ge=0, description="retries after the first try, per model")
    base_delay_s: float = Field(default=1.0, gt=0)
    max_delay_s: float = Field(default=60.0, gt=0)
    jitter: float = Field(default=0.25, ge=0, le=1, description="fraction of the delay drawn at random")
    max_retry_after_s: float = Field(default=300.0, gt=0, description="longest Retry-After honoured")

    @model_validator(mode="after")
    def _delays_ordered(self) -> RetrySettings:
        if self.max_delay_s < self.base_delay_s:
            raise ValueError(
                f"max_delay_s={self.max_delay_s} must be >= base_delay_s={self.base_delay_s}"
            )
        return self


class LLMSettings(BaseModel):
    """Everything under ``D2C_LLM__``."""

    model_config = ConfigDict(extra="forbid")

    model: str = Field(default=OFFLINE_MODEL, min_length=1)
    fallback_models: list[str] = Field(default_factory=list)
    api_key: SecretStr | None = None
    api_base: str | None = None
    api_version: str | None = None
    timeout_s: float = Field(default=120.0, gt=0, description="per-call timeout, counted from when the call "
                             "holds an endpoint slot (waiting for one is not a failure)")
    local_timeout_growth_max: float = Field(
        default=8.0, ge=1, description="a loopback endpoint's timeout may grow (doubling after each timeout, "
        "and to twice its slowest answer) up to this multiple of timeout_s")
    max_concurrency: int | None = Field(
        default=None, ge=1, description="in-flight calls per endpoint; unset: 4 for a hosted endpoint, and for a "
        "loopback api_base what the server reports (llama.cpp /props total_slots), else 1")
    max_tokens: int | None = Field(
        default=None, ge=1, description="answer length cap for requests that set no max_tokens (a small local "
        "model can otherwise run on until its context window is full)")
    max_workers: int = Field(default=16, ge=1, description="threads of Gateway.complete_many")
    retry: RetrySettings = Field(default_factory=RetrySettings)
    repair_attempts: int = Field(default=2, ge=0, description="re-prompts after an invalid answer")
    cache_mode: CacheMode = CacheMode.READ_WRITE
    cache_path: Path = Path(".cache/llm_gateway/cache.sqlite")
    ledger_path: Path | None = None
    providers: dict[str, ProviderConfig] = Field(default_factory=dict)
    preflight: bool = Field(default=True, description="check the key and the model (litellm's environment "
                            "validation, then a one-token probe) before a run that uses them is created")
    preflight_ttl_s: float = Field(default=900.0, ge=0, description="how long a passed preflight is trusted")

    @field_validator("fallback_models")
    @classmethod
    def _no_empty_model(cls, value: list[str]) -> list[str]:
        for model in value:
            if not model.strip():
                raise ValueError(f"fallback_models={value!r} holds an empty model string")
        return value

    @field_validator("providers")
    @classmethod
    def _lower_provider_names(cls, value: dict[str, ProviderConfig]) -> dict[str, ProviderConfig]:
        return {name.lower(): config for name, config in value.items()}


class GatewaySettings(BaseSettings):
    """The gateway's settings object (env prefix ``D2C_``, nested delimiter ``__``)."""

    model_config = SettingsConfigDict(
        env_prefix="D2C_", env_nested_delimiter="__", extra="ignore", case_sensitive=False
    )

    llm: LLMSettings = Field(default_factory=LLMSettings)
    openai_api_key: SecretStr | None = None
    anthropic_api_key: SecretStr | None = None
    gemini_api_key: SecretStr | None = None
    azure_api_key: SecretStr | None = None
    azure_api_base: str | None = None
    azure_api_version: str | None = None

    def secret_values(self) -> list[str]:
        """Every key this object holds, for scrubbing error text (never for logging)."""
        secrets = [self.llm.api_key, self.openai_api_key, self.anthropic_api_key, self.gemini_api_key,
                   self.azure_api_key]
        secrets += [config.api_key for config in self.llm.providers.values()]
        return [s.get_secret_value() for s in secrets if s is not None and s.get_secret_value()]
