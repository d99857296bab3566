"""Conditional GETs: polled resources carry an ETag; `If-None-Match` with it answers 304, no body.

Run-scoped resources derive their ETag from the run's `version` (read *before* the body is built, so
an ETag is never newer than its body); other resources hash their body.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable

from fastapi import Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel

CACHE_CONTROL = "no-cache"  # clients may keep a copy but must revalidate it


def make_etag(*parts: object) -> str:
    digest = hashlib.sha256("\x1f".join(str(p) for p in parts).encode()).hexdigest()[:32]
    return f'"{digest}"'


def matches(request: Request, etag: str) -> bool:
    header = request.headers.get("if-none-match")
    if not header:
        return False
    tags = [t.strip() for t in header.split(",")]
    bare = etag.removeprefix("W/")
    return any(t == "*" or t.removeprefix("W/") == bare for t in tags)


def not_modified(etag: str) -> Response:
    return Response(status_code=304, headers={"ETag": etag, "Cache-Control": CACHE_CONTROL})


def json_response(model: BaseModel, etag: str, status: int = 200) -> JSONResponse:
    return JSONResponse(model.model_dump(mode="json"), status_code=status,
                        headers={"ETag": etag, "Cache-Control": CACHE_CONTROL})


def conditional(request: Request, etag: str, build: Callable[[], BaseModel]) -> Response:
    """304 if the client has `etag`, else the model `build()` makes, with the ETag."""
    if matches(request, etag):
        return not_modified(etag)
    return json_response(build(), etag)


def conditional_by_body(request: Request, model: BaseModel) -> Response:
    """For resources without a version: the ETag is the body's hash."""
    body = model.model_dump(mode="json")
    etag = make_etag(json.dumps(body, sort_keys=True, separators=(",", ":")))
    if matches(request, etag):
        return not_modified(etag)
    return JSONResponse(body, headers={"ETag": etag, "Cache-Control": CACHE_CONTROL})
