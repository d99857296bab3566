"""Scrubbing of provider keys out of text (error messages, third-party log records).

The gateway never logs or stores a key; this is the second line of defence for text it does not write
itself: a provider that echoes the key in its error body, or a library log line.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable

MASK = "***"
_MIN_SECRET_LENGTH = 4

# Loggers of the libraries that see keys: litellm, the OpenAI SDK, and the HTTP stack under them. A logger's
# filter does not see records of its child loggers, so the children these libraries log on are listed.
THIRD_PARTY_LOGGERS = (
    "LiteLLM", "LiteLLM Router", "LiteLLM Proxy", "litellm",
    "openai", "openai._base_client",
    "httpx", "httpcore", "httpcore.connection", "httpcore.http11", "httpcore.http2", "httpcore.proxy",
)


class Redactor:
    """Replaces every known secret by ``***``. Thread-safe; secrets can be added, never listed."""

    def __init__(self, secrets: Iterable[str] = ()) -> None:
        self._lock = threading.Lock()
        self._secrets: set[str] = set()
        self.add(secrets)

    def add(self, secrets: Iterable[str]) -> None:
        with self._lock:
            self._secrets.update(s for s in secrets if s and len(s) >= _MIN_SECRET_LENGTH)

    def scrub(self, text: str) -> str:
        with self._lock:
            secrets = sorted(self._secrets, key=len, reverse=True)
        for secret in secrets:
            if secret in text:
                text = text.replace(secret, MASK)
        return text


class RedactingFilter(logging.Filter):
    """A logging filter that rewrites a record's message with the secrets masked."""

    def __init__(self, redactor: Redactor) -> None:
        super().__init__("llm_gateway.redaction")
        self.redactor = redactor

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            message = record.getMessage()
        except Exception:  # a malformed third-party record: leave it to the handler
            return True
        scrubbed = self.redactor.scrub(message)
        if scrubbed != message:
            record.msg = scrubbed
            record.args = None
        return True


_process_redactor = Redactor()
_installed = False
_install_lock = threading.Lock()


def protect_third_party_logs(secrets: Iterable[str]) -> None:
    """Register ``secrets`` with the process-wide filter on the loggers of litellm, openai and httpx."""
    global _installed
    _process_redactor.add(secrets)
    with _install_lock:
        if _installed:
            return
        log_filter = RedactingFilter(_process_redactor)
        for name in THIRD_PARTY_LOGGERS:
            logging.getLogger(name).addFilter(log_filter)
        _installed = True
