"""Exceptions the gateway raises. Every message names the value and the rule it broke."""

from __future__ import annotations

from collections.abc import Sequence
from enum import StrEnum


class GatewayError(Exception):
    """Base class of every error raised by services.llm_gateway."""


class GatewayConfigError(GatewayError, ValueError):
    """A setting or a request cannot work (unknown provider, missing Azure API version, ...)."""


class FailureKind(StrEnum):
    """Why one transport try failed; the first four are transient and retried."""

    RATE_LIMITED = "rate_limited"
    SERVER_ERROR = "server_error"
    TIMEOUT = "timeout"
    CONNECTION_ERROR = "connection_error"
    REJECTED = "rejected"

    @property
    def retryable(self) -> bool:
        return self is not FailureKind.REJECTED


class TransportError(GatewayError):
    """One provider try failed. ``message`` is already scrubbed of secrets."""

    def __init__(
        self,
        kind: FailureKind,
        model: str,
        message: str,
        *,
        status_code: int | None = None,
        retry_after_s: float | None = None,
    ) -> None:
        self.kind = kind
        self.model = model
        self.message = message
        self.status_code = status_code
        self.retry_after_s = retry_after_s
        status = f" (HTTP {status_code})" if status_code is not None else ""
        super().__init__(f"{model}: {kind.value}{status}: {message}")

    @property
    def retryable(self) -> bool:
        return self.kind.retryable


class ProviderUnavailableError(GatewayError):
    """Every model of the chain (primary and fallbacks) failed after its retries."""

    def __init__(self, role: str, failures: Sequence[TransportError]) -> None:
        self.role = role
        self.failures = list(failures)
        detail = "; ".join(str(f) for f in self.failures) or "no model was tried"
        super().__init__(
            f"no model answered the {role!r} request after retries and fallbacks: {detail}"
        )


class CacheMissError(GatewayError):
    """Cache-only (replay) mode found no stored answer for a request."""

    def __init__(self, *, key: str, role: str, phase: str, model: str, run_id: str, round: int, sample: int,
                 attempt: int) -> None:
        self.key = key
        self.role = role
        self.phase = phase
        self.model = model
        self.run_id = run_id
        self.round = round
        self.sample = sample
        self.attempt = attempt
        super().__init__(
            f"cache-only mode: no cached answer for role {role!r} (phase {phase!r}, run {run_id!r}, "
            f"round {round}, sample {sample}, repair attempt {attempt}, model {model!r}) under key {key}; "
            "cache-only replays recorded answers only — run once with D2C_LLM__CACHE_MODE=read_write to record it"
        )


class InvalidOutputError(GatewayError):
    """Raised by ``LLMResult.unwrap()`` when no attempt produced a valid answer."""

    def __init__(self, role: str, attempts: int, errors: Sequence[str]) -> None:
        self.role = role
        self.attempts = attempts
        self.errors = list(errors)
        joined = "; ".join(self.errors)
        super().__init__(
            f"the {role!r} answer stayed invalid after {attempts} attempt(s) (1 answer + repairs): {joined}"
        )


class OfflineContextError(GatewayError, ValueError):
    """The structured ``context`` of a request to the offline agent breaks the contract of docs/gateway.md."""
