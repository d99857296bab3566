"""Per-provider concurrency limit: at most N calls in flight to one provider, across threads."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager


class ProviderLimiter:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._slots: dict[str, tuple[int, threading.BoundedSemaphore]] = {}

    def _semaphore(self, provider: str, limit: int) -> threading.BoundedSemaphore:
        if limit < 1:
            raise ValueError(f"max_concurrency={limit} for provider {provider!r} must be >= 1")
        with self._lock:
            known = self._slots.get(provider)
            if known is None:
                known = (limit, threading.BoundedSemaphore(limit))
                self._slots[provider] = known
            return known[1]

    def limit_of(self, provider: str) -> int | None:
        with self._lock:
            known = self._slots.get(provider)
        return None if known is None else known[0]

    @contextmanager
    def slot(self, provider: str, limit: int) -> Iterator[None]:
        """Hold one of ``limit`` slots of ``provider`` (the first limit seen for a provider is kept)."""
        semaphore = self._semaphore(provider, limit)
        semaphore.acquire()
        try:
            yield
        finally:
            semaphore.release()
