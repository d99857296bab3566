"""ASGI middleware in front of the whole app: who may send a request, and how much of it.

FastAPI reads and parses a request's body before any dependency runs, so a route's auth dependency
alone would read a 100 MB anonymous `POST /api/runs` before refusing it. `RequestGate` decides from
the request line and headers alone, before anything reads the body:

1. the caller (`Guard.problem`: the bearer token when one is configured, else the loopback rule for
   changes), for every path but the public ones (the dashboard's static shell and the bare
   liveness/readiness probes, which hold no data);
2. the body's size: a `Content-Length` above `max_body_bytes` gets its 413 at once, and a body sent
   without one (chunked) is counted as it is read and refused with 413 when it passes the limit.

Refusals are the API's error body (`{"message", "errors"}`).
"""

from __future__ import annotations

import json
from collections.abc import Callable

from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.orchestrator.api.auth import Guard
from services.orchestrator.api.errors import ApiError

PUBLIC_PREFIXES = ("/static/",)
PUBLIC_PATHS = frozenset({"/", "/livez", "/readyz"})


def is_public(path: str) -> bool:
    """Paths that answer without credentials: they hold no data."""
    return path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)


async def send_error(send: Send, error: ApiError) -> None:
    body = json.dumps({"message": error.message, "errors": []}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    headers += [(k.lower().encode("latin-1"), v.encode("latin-1")) for k, v in error.headers.items()]
    await send({"type": "http.response.start", "status": error.status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def too_large(limit: int) -> str:
    return f"the request body is larger than {limit:,} bytes, the service's limit (D2C_MAX_BODY_BYTES)"


class RequestGate:
    """Authenticate from the headers and cap the body, before the app (or anything) reads it."""

    def __init__(self, app: ASGIApp, *, guard: Guard, max_body_bytes: int,
                 public: Callable[[str], bool] = is_public):
        self.app = app
        self.guard = guard
        self.max_body_bytes = max_body_bytes
        self.public = public

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        if not self.public(scope["path"]):
            client = scope.get("client")
            problem = self.guard.problem(scope["method"], scope["path"], headers.get("authorization"),
                                         client[0] if client else None)
            if problem is not None:
                await send_error(send, problem)
                return
        declared = headers.get("content-length")
        if declared is not None:
            try:
                size = int(declared)
            except ValueError:
                await send_error(send, ApiError(400, f"Content-Length {declared[:40]!r} is not a number of bytes"))
                return
            if size > self.max_body_bytes:
                await send_error(send, ApiError(413, too_large(self.max_body_bytes)))
                return
        await self.app(scope, self._counting(receive), send)

    def _counting(self, receive: Receive) -> Receive:
        limit = self.max_body_bytes
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    # Raised where the app reads the body: FastAPI re-raises HTTPExceptions from there, and
                    # the app's handler answers it in the API's error body.
                    raise HTTPException(413, too_large(limit))
            return message

        return counted


# Sent with every response. The dashboard is vendored (no CDN): its script, style sheet and pictures
# come from this origin (pictures and rollout videos as blob: URLs of fetched files, the favicon as a data: URL).
SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
                               "media-src 'self' blob:; connect-src 'self'; font-src 'self'; object-src 'none'; base-uri 'none'; "
                               "form-action 'self'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}


class SecurityHeaders:
    """Add SECURITY_HEADERS to every HTTP response (headers the app set itself are kept)."""

    def __init__(self, app: ASGIApp, headers: dict[str, str] | None = None):
        self.app = app
        self.headers = [(k.lower().encode("latin-1"), v.encode("latin-1"))
                        for k, v in (headers or SECURITY_HEADERS).items()]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                present = {name.lower() for name, _ in message.get("headers", [])}
                extra = [(k, v) for k, v in self.headers if k not in present]
                message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        await self.app(scope, receive, with_headers)
