"""Is a model usable, before a run that needs it is created? (docs/gateway.md, "Preflight")

Two checks, cheapest first, for the model and each of its fallbacks until one passes:

1. the environment: the route's credentials (services.llm_gateway.providers) and litellm's own
   `validate_environment`, which names the variables a provider needs (OPENAI_API_KEY, AZURE_API_BASE,
   ...); a missing one is reported with the D2C_* variable that supplies it;
2. a one-token probe: one chat completion with max_tokens=1 through the gateway's transport (one try,
   no retries). A refused key (401/403), an unknown model (404) or an endpoint that cannot be reached
   fails the check; a rate limit, a server error or a timeout does not (the key and model may be fine,
   the run's own retries deal with those) and is reported as a warning.

Verdicts are cached per (model, api_base, key fingerprint) for `ttl_s` (failures for `failure_ttl_s`),
in memory and, when a path is given, in a small JSON file (a command line is a new process each time).
The fingerprint is the first 16 hex digits of the key's sha256: the key itself is never stored.
The offline agents need no check.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field

from services.llm_gateway.errors import FailureKind, GatewayConfigError, TransportError
from services.llm_gateway.providers import Route, resolve_route
from services.llm_gateway.redaction import Redactor
from services.llm_gateway.request import DecodingParams, Message
from services.llm_gateway.settings import OFFLINE_MODEL, GatewaySettings
from services.llm_gateway.transport import Transport, TransportCall

PROBE_PROMPT = "Reply with the single word OK."
PROBE_TIMEOUT_S = 30.0
# litellm's variable -> the D2C_* variables that give the gateway the same value (docs/configuration.md).
_D2C_VARIABLES = {
    "OPENAI_API_KEY": ("D2C_OPENAI_API_KEY", "D2C_LLM__API_KEY"),
    "ANTHROPIC_API_KEY": ("D2C_ANTHROPIC_API_KEY", "D2C_LLM__API_KEY"),
    "GEMINI_API_KEY": ("D2C_GEMINI_API_KEY", "D2C_LLM__API_KEY"),
    "GOOGLE_API_KEY": ("D2C_GEMINI_API_KEY", "D2C_LLM__API_KEY"),
    "AZURE_API_KEY": ("D2C_AZURE_API_KEY", "D2C_LLM__API_KEY"),
    "AZURE_API_BASE": ("D2C_AZURE_API_BASE", "D2C_LLM__API_BASE"),
    "AZURE_API_VERSION": ("D2C_AZURE_API_VERSION", "D2C_LLM__API_VERSION"),
}
# Answers that say nothing against the key or the model: the run goes ahead, with a warning.
_INCONCLUSIVE = (FailureKind.RATE_LIMITED, FailureKind.SERVER_ERROR, FailureKind.TIMEOUT)
_INCONCLUSIVE_STATUS = (400, 408, 409, 422)  # a parameter the probe sent, not the key or the model


class ModelCheck(BaseModel):
    """The verdict on one model."""

    model: str
    ok: bool
    checked: Literal["offline", "environment", "probe"] = Field(
        description="how far the check went: offline (nothing to check), environment (failed there), probe")
    cached: bool = False
    message: str = Field(description="what was found; for a failure, what to set or fix")
    missing: list[str] = Field(default_factory=list, description="variables to set (D2C_* first)")
    status_code: int | None = None
    warning: str | None = None
    checked_at: float = Field(default_factory=time.time)


class ModelUnusable(GatewayConfigError):
    """No model of the chain passed the preflight; `checks` says why for each."""

    def __init__(self, checks: list[ModelCheck]):
        self.checks = checks
        super().__init__("; ".join(c.message for c in checks))

    @property
    def missing(self) -> list[str]:
        return [name for c in self.checks for name in c.missing]


def key_fingerprint(route: Route) -> str:
    key = route.api_key.get_secret_value() if route.api_key is not None else ""
    # litellm falls back to the provider's own variables when the call carries no key: those count too.
    if not key:
        key = "env:" + "|".join(f"{n}={os.environ.get(n, '')}" for n in _D2C_VARIABLES if n in os.environ)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def d2c_variables(litellm_name: str, provider: str) -> list[str]:
    """The D2C_* variables that supply litellm's `litellm_name` for `provider`."""
    if litellm_name in _D2C_VARIABLES:
        return list(_D2C_VARIABLES[litellm_name])
    field = "API_BASE" if litellm_name.endswith("API_BASE") else (
        "API_VERSION" if litellm_name.endswith("API_VERSION") else "API_KEY")
    return [f"D2C_LLM__PROVIDERS__{provider.upper()}__{field}", f"D2C_LLM__{field}"]


class Preflight:
    """Checks models before runs are created; one per process (its cache is shared by every check)."""

    def __init__(self, settings: GatewaySettings, *, transport: Transport | None = None,
                 cache_path: str | os.PathLike | None = None, ttl_s: float | None = None,
                 failure_ttl_s: float | None = None, clock: Callable[[], float] = time.time):
        self.settings = settings
        self._transport = transport
        self.cache_path = Path(cache_path) if cache_path is not None else None
        self.ttl_s = settings.llm.preflight_ttl_s if ttl_s is None else ttl_s
        self.failure_ttl_s = min(self.ttl_s, 60.0) if failure_ttl_s is None else failure_ttl_s
        self.clock = clock
        self._lock = threading.Lock()
        self._memory: dict[str, ModelCheck] = {}
        self.probes = 0  # probes sent by this object (tests, logs)

    # ---- the checks ----------------------------------------------------------------------------------------
    def check_chain(self, model: str) -> list[ModelCheck]:
        """The model, then its fallbacks, until one passes; ModelUnusable when none does."""
        checks: list[ModelCheck] = []
        for name in [model, *[m for m in self.settings.llm.fallback_models if m != model]]:
            check = self.check(name)
            checks.append(check)
            if check.ok:
                return checks
        raise ModelUnusable(checks)

    def check(self, model: str) -> ModelCheck:
        if model.strip() == OFFLINE_MODEL:
            return ModelCheck(model=model, ok=True, checked="offline", message="the offline agents need no key")
        try:
            route = resolve_route(model, self.settings)
        except GatewayConfigError as exc:
            missing = [w.strip(" ,()") for w in str(exc).split() if w.strip(" ,()").startswith("D2C_")]
            return ModelCheck(model=model, ok=False, checked="environment", message=str(exc), missing=missing)
        missing = self._environment(route)
        if missing is not None:
            return missing
        key = self._cache_key(route)
        cached = self._cached(key)
        if cached is not None:
            return cached.model_copy(update={"cached": True})
        check = self._probe(route)
        if check.warning is None:  # an inconclusive probe is asked again next time
            self._store(key, check)
        return check

    def _environment(self, route: Route) -> ModelCheck | None:
        from services.llm_gateway.transport import load_litellm

        litellm = load_litellm()
        found = litellm.validate_environment(
            model=route.model, api_key=route.api_key.get_secret_value() if route.api_key is not None else None,
            api_base=route.api_base, api_version=route.api_version)
        names = list(found.get("missing_keys") or [])
        if not names:
            return None
        variables = list(dict.fromkeys(v for n in names for v in d2c_variables(n, route.provider)[:1]))
        detail = ", ".join(f"{n} (set {' or '.join(d2c_variables(n, route.provider))})" for n in names)
        return ModelCheck(model=route.model, ok=False, checked="environment", missing=variables,
                          message=f"model {route.model!r} cannot be called: litellm reports missing {detail}")

    def _probe(self, route: Route) -> ModelCheck:
        transport = self._transport
        if transport is None:
            from services.llm_gateway.transport import LiteLLMTransport

            transport = self._transport = LiteLLMTransport(Redactor(self.settings.secret_values()),
                                                           self.settings.secret_values())
        call = TransportCall(model=route.model, messages=[Message(role="user", content=PROBE_PROMPT)],
                             decoding=DecodingParams(max_tokens=1), timeout_s=min(self.settings.llm.timeout_s,
                                                                                  PROBE_TIMEOUT_S),
                             api_key=route.api_key, api_base=route.api_base, api_version=route.api_version,
                             role="preflight", phase="preflight")
        self.probes += 1
        where = f" at {route.api_base}" if route.api_base else ""
        try:
            transport.send(call)
        except TransportError as exc:
            if exc.kind in _INCONCLUSIVE or (exc.kind is FailureKind.REJECTED
                                             and exc.status_code in _INCONCLUSIVE_STATUS):
                return ModelCheck(model=route.model, ok=True, checked="probe", status_code=exc.status_code,
                                  message=f"model {route.model!r}{where} answered the probe with {exc.kind.value}",
                                  warning=f"the one-token probe of {route.model!r} was inconclusive ({exc}); the "
                                          "run goes ahead and retries as usual")
            return ModelCheck(model=route.model, ok=False, checked="probe", status_code=exc.status_code,
                              message=self._refusal(route, exc, where))
        return ModelCheck(model=route.model, ok=True, checked="probe",
                          message=f"model {route.model!r}{where} answered a one-token probe")

    @staticmethod
    def _refusal(route: Route, exc: TransportError, where: str) -> str:
        status = exc.status_code
        if exc.kind is FailureKind.CONNECTION_ERROR:
            return f"model {route.model!r}: cannot reach the endpoint{where or ' of ' + route.provider} ({exc.message})"
        if status in (401, 403):
            keys = " or ".join(d2c_variables(f"{route.provider.upper()}_API_KEY", route.provider))
            return (f"model {route.model!r}{where}: the provider refused the key (HTTP {status}); check {keys} "
                    f"({exc.message})")
        if status == 404:
            return f"model {route.model!r}{where}: the provider does not know this model (HTTP 404) ({exc.message})"
        return f"model {route.model!r}{where}: the one-token probe was refused (HTTP {status}) ({exc.message})"

    # ---- the cache ---------------------------------------------------------------------------------------
    def _cache_key(self, route: Route) -> str:
        return f"{route.model}|{route.api_base or ''}|{route.api_version or ''}|{key_fingerprint(route)}"

    def _cached(self, key: str) -> ModelCheck | None:
        with self._lock:
            check = self._memory.get(key) or self._read_file().get(key)
        if check is None:
            return None
        ttl = self.ttl_s if check.ok else self.failure_ttl_s
        return check if self.clock() - check.checked_at < ttl else None

    def _store(self, key: str, check: ModelCheck) -> None:
        check = check.model_copy(update={"checked_at": self.clock()})
        with self._lock:
            self._memory[key] = check
            if self.cache_path is None:
                return
            stored = self._read_file()
            stored[key] = check
            now = self.clock()
            keep = {k: c for k, c in stored.items() if now - c.checked_at < max(self.ttl_s, self.failure_ttl_s)}
            # No folder is created for it (a refused command leaves nothing behind); a missing or read-only
            # folder only costs the next process a probe.
            with contextlib.suppress(OSError):
                tmp = self.cache_path.with_name(f".{self.cache_path.name}.{os.getpid()}.tmp")
                tmp.write_text(json.dumps({k: c.model_dump(mode="json") for k, c in keep.items()}, indent=1))
                os.replace(tmp, self.cache_path)

    def _read_file(self) -> dict[str, ModelCheck]:
        if self.cache_path is None:
            return {}
        try:
            raw = json.loads(self.cache_path.read_text())
            return {k: ModelCheck.model_validate(v) for k, v in raw.items()}
        except (OSError, ValueError, AttributeError):
            return {}
