"""Backoff arithmetic: exponential delay with jitter, honouring a server's Retry-After."""

from __future__ import annotations

import random
import time
from collections.abc import Mapping
from email.utils import parsedate_to_datetime

from services.llm_gateway.settings import RetrySettings


def parse_retry_after(headers: Mapping[str, str] | None, *, now: float | None = None) -> float | None:
    """Seconds to wait from ``retry-after-ms`` (OpenAI) or ``retry-after`` (seconds or HTTP date)."""
    if not headers:
        return None
    lowered = {str(k).lower(): str(v) for k, v in headers.items()}
    raw_ms = lowered.get("retry-after-ms")
    if raw_ms is not None:
        try:
            return max(0.0, float(raw_ms) / 1000.0)
        except ValueError:
            pass
    raw = lowered.get("retry-after")
    if raw is None:
        return None
    raw = raw.strip()
    try:
        return max(0.0, float(raw))
    except ValueError:
        pass
    try:
        when = parsedate_to_datetime(raw)
    except (TypeError, ValueError, IndexError):
        return None
    if when is None:
        return None
    current = time.time() if now is None else now
    return max(0.0, when.timestamp() - current)


def backoff_delay(
    retry_index: int, policy: RetrySettings, rng: random.Random, retry_after_s: float | None = None
) -> float:
    """Delay before retry number ``retry_index`` (0 for the first retry).

    Exponential: ``base * 2**retry_index`` capped at ``max_delay_s``, of which a ``jitter`` fraction is drawn
    at random (so the delay lies in ``[d * (1 - jitter), d]``). A server's Retry-After (capped at
    ``max_retry_after_s``) is a floor: the delay is at least that, plus a jitter of up to
    ``jitter * base_delay_s`` so that concurrent callers do not all come back at the same instant.
    """
    if retry_index < 0:
        raise ValueError(f"retry_index={retry_index} must be >= 0")
    exponential = min(policy.max_delay_s, policy.base_delay_s * (2.0 ** retry_index))
    delay = exponential * (1.0 - policy.jitter * rng.random())
    if retry_after_s is not None:
        floor = min(max(retry_after_s, 0.0), policy.max_retry_after_s)
        delay = max(delay, floor + policy.jitter * policy.base_delay_s * rng.random())
    return delay
