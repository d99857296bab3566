"""What a caller asks the gateway for: messages, expected output, decoding, and ledger tags."""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

ERROR_PLACEHOLDER = "{error}"

DEFAULT_REPAIR_TEMPLATE = (
    "## Error\n"
    "Your previous answer could not be used:\n\n"
    "{error}\n\n"
    "## Instructions\n"
    "Fix exactly this problem and answer again, in the required output format and nothing else."
)

# A domain check: receives the parsed value, returns error strings (or None / [] when it passes).
Validator = Callable[[Any], list[str] | None]

# litellm arguments the gateway owns; a request may not set them through ``DecodingParams.extra``.
_RESERVED_EXTRA = frozenset({
    "model", "messages", "api_key", "api_base", "base_url", "api_version", "timeout", "num_retries",
    "max_retries", "fallbacks", "context_window_fallback_dict", "stream", "n", "caching", "cache",
    "metadata", "litellm_logging_obj", "client",
})


class Message(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    role: Literal["system", "user", "assistant"]
    content: str


class OutputKind(StrEnum):
    JSON = "json"  # one JSON object, validated against ``schema`` when given
    PYTHON = "python"  # exactly one ```python fenced block that parses
    SENTENCE = "sentence"  # one line of plain prose (no code fence)
    TEXT = "text"  # any non-empty text


class OutputSpec(BaseModel):
    """What a valid answer looks like and how to ask for a repair."""

    model_config = ConfigDict(arbitrary_types_allowed=True, extra="forbid", populate_by_name=True)

    kind: OutputKind = OutputKind.TEXT
    schema_: type[BaseModel] | None = Field(default=None, alias="schema")
    validators: list[Validator] = Field(default_factory=list)
    repair_template: str = DEFAULT_REPAIR_TEMPLATE

    @field_validator("repair_template")
    @classmethod
    def _template_has_placeholder(cls, value: str) -> str:
        if ERROR_PLACEHOLDER not in value:
            raise ValueError(
                f"repair_template must contain the placeholder {ERROR_PLACEHOLDER!r}; got {value[:80]!r}"
            )
        return value

    @model_validator(mode="after")
    def _schema_only_for_json(self) -> OutputSpec:
        if self.schema_ is not None and self.kind is not OutputKind.JSON:
            raise ValueError(f"schema is only used with kind='json', not kind={self.kind.value!r}")
        return self

    @classmethod
    def for_json(cls, schema: type[BaseModel] | None = None, **kwargs: Any) -> OutputSpec:
        return cls(kind=OutputKind.JSON, schema=schema, **kwargs)

    @classmethod
    def for_python(cls, **kwargs: Any) -> OutputSpec:
        return cls(kind=OutputKind.PYTHON, **kwargs)

    @classmethod
    def for_sentence(cls, **kwargs: Any) -> OutputSpec:
        return cls(kind=OutputKind.SENTENCE, **kwargs)

    @classmethod
    def for_text(cls, **kwargs: Any) -> OutputSpec:
        return cls(kind=OutputKind.TEXT, **kwargs)


class DecodingParams(BaseModel):
    """Sampling parameters sent to the provider (unset ones are not sent). Part of the cache key."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    temperature: float | None = Field(default=None, ge=0, le=2)
    top_p: float | None = Field(default=None, gt=0, le=1)
    max_tokens: int | None = Field(default=None, ge=1)
    seed: int | None = None
    stop: list[str] | None = None
    extra: dict[str, Any] = Field(default_factory=dict, description="other litellm arguments, e.g. reasoning_effort")

    @field_validator("extra")
    @classmethod
    def _no_reserved(cls, value: dict[str, Any]) -> dict[str, Any]:
        clash = sorted(set(value) & _RESERVED_EXTRA)
        if clash:
            raise ValueError(f"extra may not set {clash}: the gateway sets these itself")
        return value

    def provider_kwargs(self) -> dict[str, Any]:
        kwargs: dict[str, Any] = {
            name: getattr(self, name)
            for name in ("temperature", "top_p", "max_tokens", "seed", "stop")
            if getattr(self, name) is not None
        }
        kwargs.update(self.extra)
        return kwargs


class LLMRequest(BaseModel):
    """One logical LLM request (its repairs and retries included)."""

    model_config = ConfigDict(arbitrary_types_allowed=True, extra="forbid")

    role: str = Field(min_length=1, description="design, critique, reward, judge, reflection, single_agent, ...")
    messages: list[Message] = Field(min_length=1)
    output: OutputSpec = Field(default_factory=OutputSpec)
    context: dict[str, Any] = Field(default_factory=dict, description="machine-readable facts for offline agents")
    model: str | None = Field(default=None, description="None: settings.llm.model")
    fallback_models: list[str] | None = Field(default=None, description="None: settings.llm.fallback_models")
    decoding: DecodingParams = Field(default_factory=DecodingParams)
    sample: int = Field(default=0, ge=0, description="index among N samples of one prompt; part of the cache key")
    seed: int | None = Field(default=None, description="run seed; drives the offline agents, part of the cache key")
    timeout_s: float | None = Field(default=None, gt=0)
    max_repairs: int | None = Field(default=None, ge=0)
    # ledger tags
    run_id: str = "adhoc"
    round: int = Field(default=0, ge=0)
    phase: str = ""
    index: int = Field(default=0, ge=0, description="candidate index within the phase")

    @model_validator(mode="after")
    def _phase_defaults_to_role(self) -> LLMRequest:
        if not self.phase:
            self.phase = self.role
        return self
