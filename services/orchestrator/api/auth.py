"""Who may call what.

- `D2C_API_TOKEN` set: every endpoint (data, downloads, OpenAPI schema, health) needs
  `Authorization: Bearer <token>`; only the dashboard's static shell (`/`, `/static/*`, which hold
  no data) loads without it, and asks for the token.
- No token: reads are open to whoever can reach the bind address (127.0.0.1 by default); mutating
  endpoints (POST) are accepted from loopback clients only, and refused with 403 otherwise.
The token is compared in constant time and never logged or echoed.
"""

from __future__ import annotations

import hmac
import ipaddress
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.orchestrator.api.errors import ApiError

_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
bearer_scheme = HTTPBearer(auto_error=False, description="the service's D2C_API_TOKEN, when one is configured")


def is_loopback(host: str | None) -> bool:
    if not host:
        return False
    if host == "localhost":
        return True
    try:
        address = ipaddress.ip_address(host.split("%", 1)[0])
    except ValueError:
        return False
    mapped = getattr(address, "ipv4_mapped", None)
    return address.is_loopback or (mapped is not None and mapped.is_loopback)


class Guard:
    """The FastAPI dependency every route carries."""

    def __init__(self, token: str | None):
        self._token = token.encode() if token else None

    @property
    def enabled(self) -> bool:
        return self._token is not None

    def check(self, request: Request, credentials: HTTPAuthorizationCredentials | None) -> None:
        if self._token is not None:
            given = credentials.credentials.encode() if credentials is not None else b""
            if not given or not hmac.compare_digest(given, self._token):
                raise ApiError(401, "missing or wrong bearer token: send 'Authorization: Bearer <D2C_API_TOKEN>'",
                               headers={"WWW-Authenticate": "Bearer"})
            return
        if request.method not in _SAFE_METHODS:
            client = request.client.host if request.client else None
            if not is_loopback(client):
                raise ApiError(403, f"{request.method} {request.url.path} from {client or 'an unknown address'}: "
                                    "without D2C_API_TOKEN the service accepts changes from loopback clients only; "
                                    "set a token to allow remote clients")


def guard_dependency(guard: Guard):
    """The dependency (it also puts the bearer scheme into the OpenAPI schema)."""

    async def dependency(request: Request,
                         credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)]) -> None:
        guard.check(request, credentials)

    return dependency
