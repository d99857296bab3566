"""/api/runs: submit, list, inspect, cancel and resume runs; their archive, rounds, events, pictures."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse

from services.orchestrator.api import models as m
from services.orchestrator.api import views
from services.orchestrator.api.errors import ApiError
from services.orchestrator.api.etag import conditional, conditional_by_body, json_response, make_etag
from services.orchestrator.api.models import FieldError
from services.orchestrator.api.pictures import PictureError
from services.orchestrator.api.routes.common import (
    AUTH_ERRORS,
    CONFLICT,
    INVALID,
    NOT_FOUND,
    NOT_MODIFIED,
    RunId,
    service_of,
)
from services.orchestrator.engine.spec import Method, RunSpec
from services.orchestrator.service import SubmissionError
from services.orchestrator.storage.states import RunState
from shared.tasks import TASK_NAMES

router = APIRouter(prefix="/api/runs", tags=["runs"], responses={**AUTH_ERRORS, **INVALID})

# Event ids are 32-bit integers on every database (PostgreSQL INTEGER): a larger cursor names no event,
# and would overflow the query's parameter (a 500) instead of being refused (422).
MAX_EVENT_ID = 2**31 - 1
RoundIndex = Annotated[int, Path(ge=1, le=1000, description="the round, from 1")]


@router.post("", status_code=201, response_model=m.RunDetail, summary="Submit a run",
             responses={201: {"description": "queued; the body is the run, `id` its id",
                              "headers": {"Location": {"schema": {"type": "string"}}}}})
def create_run(body: m.RunCreate, request: Request) -> Response:
    service = service_of(request)
    spec = RunSpec.model_validate(body.model_dump())
    try:
        run = service.submit(spec)
    except SubmissionError as exc:
        raise ApiError(422, f"invalid request: {exc}", [FieldError(field=exc.field, value=exc.value,
                                                                   rule="unusable_model", message=str(exc))]) from None
    detail = views.run_detail(service.db, run.id)
    response = json_response(detail, make_etag("run", run.id, detail.version), status=201)
    response.headers["Location"] = views.run_url(run.id)
    return response


@router.get("", response_model=m.RunPage, summary="List runs (newest first)", responses=NOT_MODIFIED)
def list_runs(request: Request,
              state: Annotated[list[RunState] | None, Query(description="only runs in these states")] = None,
              task: Annotated[Literal[TASK_NAMES] | None, Query()] = None,  # type: ignore[valid-type]
              method: Annotated[Method | None, Query()] = None,
              limit: Annotated[int, Query(ge=1, le=200)] = 50,
              offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0) -> Response:
    page = service_of(request).runs.list(states=state or [], task=task, method=method.value if method else None,
                                         limit=limit, offset=offset)
    body = m.RunPage(items=views.run_summaries(service_of(request).db, list(page.runs)), total=page.total,
                     limit=limit, offset=offset)
    return conditional_by_body(request, body)


@router.get("/{run_id}", response_model=m.RunDetail, summary="A run: state, progress, best so far, LLM use",
            responses={**NOT_FOUND, **NOT_MODIFIED})
def get_run(run_id: RunId, request: Request) -> Response:
    service = service_of(request)
    etag = make_etag("run", run_id, service.runs.version(run_id))
    return conditional(request, etag, lambda: views.run_detail(service.db, run_id, service.artifact_root))


@router.get("/{run_id}/archive", response_model=m.Archive, summary="Every candidate of the run, best S first",
            responses={**NOT_FOUND, **NOT_MODIFIED})
def get_archive(run_id: RunId, request: Request) -> Response:
    service = service_of(request)
    etag = make_etag("archive", run_id, service.runs.version(run_id))
    return conditional(request, etag, lambda: views.archive(service.db, run_id))


@router.get("/{run_id}/importance", response_model=m.ParameterImportance,
            summary="How much each design parameter explains S (random forest over the scored candidates)",
            responses={**NOT_FOUND, **NOT_MODIFIED})
def get_importance(run_id: RunId, request: Request) -> Response:
    service = service_of(request)
    etag = make_etag("importance", run_id, service.runs.version(run_id))
    return conditional(request, etag, lambda: views.importance(service.db, run_id))


@router.get("/{run_id}/export.csv", response_class=PlainTextResponse,
            summary="Every candidate as CSV: S ± std, the untrained S, design parameters, metrics",
            responses={200: {"content": {"text/csv": {}}},
                       # errors stay JSON (the gate's and the route's), not the route's text/csv
                       **{code: {**spec, "content": {"application/json": {}}}
                          for code, spec in {**AUTH_ERRORS, **NOT_FOUND, **INVALID}.items()}})
def export_csv(run_id: RunId, request: Request) -> Response:
    import csv
    import io

    header, rows = views.export_rows(service_of(request).db, run_id)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([["" if v is None else v for v in row] for row in rows])
    return Response(buffer.getvalue(), media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{run_id}-candidates.csv"'})


@router.get("/{run_id}/export.json", response_model=m.RunExport,
            summary="The run and every candidate as one JSON document (what export.csv holds, with the spec)",
            responses={**NOT_FOUND})
def export_json(run_id: RunId, request: Request) -> Response:
    service = service_of(request)
    header, rows = views.export_rows(service.db, run_id)
    body = m.RunExport(run=views.run_detail(service.db, run_id, service.artifact_root),
                       columns=header, candidates=[dict(zip(header, row, strict=True)) for row in rows])
    response = JSONResponse(body.model_dump(mode="json"))
    response.headers["Content-Disposition"] = f'attachment; filename="{run_id}-candidates.json"'
    return response


@router.get("/{run_id}/rounds/{k}", response_model=m.RoundTranscript,
            summary="Round k's transcript: theses, critiques, syntheses, rewards, candidates, judges",
            responses={**NOT_FOUND, **NOT_MODIFIED})
def get_round(run_id: RunId, k: RoundIndex, request: Request) -> Response:
    service = service_of(request)
    etag = make_etag("round", run_id, k, service.runs.version(run_id))

    def build():
        try:
            return views.round_transcript(service.db, run_id, k)
        except views.RoundNotFound as exc:
            raise ApiError(404, str(exc)) from None

    return conditional(request, etag, build)


@router.get("/{run_id}/rounds/{k}/designs/{phase}/{index}/picture", response_class=FileResponse,
            summary="PNG of a thesis or synthesis design",
            responses={200: {"content": {"image/png": {}}}, **NOT_FOUND, **NOT_MODIFIED,
                       503: {"model": m.ErrorBody, "description": "no OpenGL backend to render with"}})
def design_picture(run_id: RunId, k: RoundIndex, phase: Literal["thesis", "synthesis"],
                   index: Annotated[int, Path(ge=0, le=1000)], request: Request) -> Response:
    service = service_of(request)
    try:
        task, params = views.design_params(service.db, run_id, k, phase, index)
    except LookupError as exc:
        raise ApiError(404, str(exc)) from None
    return picture_response(request, task, params)


def picture_response(request: Request, task: str, params: list[float]) -> Response:
    pictures = request.app.state.pictures
    etag = f'"{pictures.key(task, params)}"'
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers={"ETag": etag})
    try:
        path = pictures.path(task, params)
    except PictureError as exc:
        raise ApiError(503, f"cannot render the design: {exc}") from None
    except ValueError as exc:
        raise ApiError(404, f"this design cannot be built, so it has no picture: {exc}") from None
    return FileResponse(path, media_type="image/png", headers={"ETag": etag, "Cache-Control": "max-age=86400"})


@router.get("/{run_id}/events", response_model=m.Events, summary="What happened to the run, oldest first",
            responses=NOT_FOUND)
def get_events(run_id: RunId, request: Request,
               after: Annotated[int, Query(ge=0, le=MAX_EVENT_ID, description="only events with a larger id")] = 0,
               limit: Annotated[int, Query(ge=1, le=1000)] = 200) -> m.Events:
    service = service_of(request)
    service.runs.version(run_id)  # 404 for an unknown run
    events = service.runs.events(run_id, after=after, limit=limit)
    return m.Events(run_id=run_id, events=[m.EventOut(id=e.id, kind=e.kind, data=e.data, created_at=e.created_at)
                                           for e in events],
                    next_after=events[-1].id if events else after)


@router.post("/{run_id}/cancel", status_code=202, response_model=m.RunDetail, summary="Cancel a run",
             responses={**NOT_FOUND, **CONFLICT})
def cancel_run(run_id: RunId, request: Request) -> Response:
    service = service_of(request)
    service.runs.request_cancel(run_id)
    detail = views.run_detail(service.db, run_id)
    return json_response(detail, make_etag("run", run_id, detail.version), status=202)


@router.post("/{run_id}/resume", status_code=202, response_model=m.RunDetail,
             summary="Resume a failed or cancelled run (it continues where it stopped)",
             responses={**NOT_FOUND, **CONFLICT})
def resume_run(run_id: RunId, request: Request) -> Response:
    service = service_of(request)
    service.runs.resume(run_id)
    service.executor.wake()
    detail = views.run_detail(service.db, run_id)
    return json_response(detail, make_etag("run", run_id, detail.version), status=202)
