"""LLM gateway: every LLM call of the product goes through ``Gateway`` (docs/gateway.md).

Importing this package does not import litellm (that costs seconds); the first real call does.
"""

from services.llm_gateway.cache import ResponseCache
from services.llm_gateway.errors import (
    CacheMissError,
    FailureKind,
    GatewayConfigError,
    GatewayError,
    InvalidOutputError,
    OfflineContextError,
    ProviderUnavailableError,
    TransportError,
)
from services.llm_gateway.gateway import Gateway
from services.llm_gateway.ledger import (
    ComponentTotals,
    InMemoryLedger,
    LedgerEntry,
    LedgerSink,
    Outcome,
    RunTotals,
    SQLiteLedger,
    summarize,
)
from services.llm_gateway.request import (
    DEFAULT_REPAIR_TEMPLATE,
    DecodingParams,
    LLMRequest,
    Message,
    OutputKind,
    OutputSpec,
    Validator,
)
from services.llm_gateway.result import AttemptRecord, LLMResult
from services.llm_gateway.settings import (
    OFFLINE_MODEL,
    CacheMode,
    GatewaySettings,
    LLMSettings,
    ProviderConfig,
    RetrySettings,
)

__all__ = [
    "DEFAULT_REPAIR_TEMPLATE",
    "OFFLINE_MODEL",
    "AttemptRecord",
    "CacheMissError",
    "CacheMode",
    "ComponentTotals",
    "DecodingParams",
    "FailureKind",
    "Gateway",
    "GatewayConfigError",
    "GatewayError",
    "GatewaySettings",
    "InMemoryLedger",
    "InvalidOutputError",
    "LLMRequest",
    "LLMResult",
    "LLMSettings",
    "LedgerEntry",
    "LedgerSink",
    "Message",
    "OfflineContextError",
    "Outcome",
    "OutputKind",
    "OutputSpec",
    "ProviderConfig",
    "ProviderUnavailableError",
    "ResponseCache",
    "RetrySettings",
    "RunTotals",
    "SQLiteLedger",
    "TransportError",
    "Validator",
    "summarize",
]
