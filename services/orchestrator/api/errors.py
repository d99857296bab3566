"""Every error the API answers is an ErrorBody: a message naming the field, the value and the rule."""

from __future__ import annotations

import json
import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.orchestrator.api.models import ErrorBody, FieldError
from services.orchestrator.storage.runs import RunNotFound
from services.orchestrator.storage.states import TransitionError

logger = logging.getLogger("d2c.api")

_LOCATIONS = {"body", "query", "path", "header", "cookie"}


class ApiError(Exception):
    def __init__(self, status: int, message: str, errors: list[FieldError] | None = None,
                 headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status, self.message, self.errors, self.headers = status, message, errors or [], headers or {}


def _small(value: Any) -> Any:
    """The refused value, if it is small enough to echo (a whole request body is not)."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
        value = text
    return value if len(text) <= 200 else text[:197] + "..."


def field_errors(exc: RequestValidationError) -> list[FieldError]:
    out = []
    for err in exc.errors():
        loc = [str(p) for p in err.get("loc", ())]
        where = loc[0] if loc and loc[0] in _LOCATIONS else "body"
        rest = loc[1:] if loc and loc[0] in _LOCATIONS else loc
        field = ".".join(rest) if rest else where
        if where in ("query", "path", "header"):
            field = f"{where}.{field}" if rest else where
        value = _small(err.get("input")) if err.get("type") != "missing" else None
        shown = f" = {json.dumps(value) if not isinstance(value, str) else repr(value)}" if value is not None else ""
        out.append(FieldError(field=field, value=value, rule=err.get("type", "invalid"),
                              message=f"{field}{shown}: {err.get('msg', 'invalid')}"))
    return out


def _body(status: int, message: str, errors: list[FieldError] | None = None,
          headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(ErrorBody(message=message, errors=errors or []).model_dump(mode="json"), status_code=status,
                        headers=headers)


def install(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError):
        return _body(exc.status, exc.message, exc.errors, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        errors = field_errors(exc)
        summary = "; ".join(f"{e.message} (rule {e.rule})" for e in errors[:5])
        return _body(422, f"invalid request: {summary}", errors)

    @app.exception_handler(RunNotFound)
    async def _not_found(request: Request, exc: RunNotFound):
        return _body(404, str(exc))

    @app.exception_handler(TransitionError)
    async def _conflict(request: Request, exc: TransitionError):
        return _body(409, str(exc))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        message = exc.detail if isinstance(exc.detail, str) else "request refused"
        if exc.status_code == 400 and message == "There was an error parsing the body":  # not UTF-8 / not JSON
            error = FieldError(field="body", value=None, rule="json_invalid",
                               message="body: the request body cannot be decoded as UTF-8 JSON")
            return _body(422, f"invalid request: {error.message} (rule json_invalid)", [error])
        if exc.status_code == 404 and message == "Not Found":
            message = f"no such path: {request.url.path}"
        elif exc.status_code == 405:
            message = f"method {request.method} is not allowed on {request.url.path}"
        return _body(exc.status_code, message, headers=getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception):
        logger.exception("unhandled error on %s %s", request.method, request.url.path)
        return _body(500, "internal error; the service log has the details")
