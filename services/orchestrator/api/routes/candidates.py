"""/api/candidates: one candidate's design, XML, reward code, validation, metrics, curve and files."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request, Response
from fastapi.responses import FileResponse

from services.orchestrator.api import models as m
from services.orchestrator.api import views
from services.orchestrator.api.artifact_paths import ArtifactMissing, ArtifactPathError, resolve_artifact
from services.orchestrator.api.errors import ApiError
from services.orchestrator.api.etag import conditional, make_etag
from services.orchestrator.api.routes.common import (
    AUTH_ERRORS,
    INVALID,
    NOT_FOUND,
    NOT_MODIFIED,
    CandidateId,
    service_of,
)
from services.orchestrator.api.routes.runs import picture_response

router = APIRouter(prefix="/api/candidates", tags=["candidates"], responses={**AUTH_ERRORS, **INVALID, **NOT_FOUND})

ArtifactName = Annotated[str, Path(min_length=1, max_length=300, description="a file name in the candidate's "
                                                                             "folder, e.g. result.json")]
_MEDIA_TYPES = {".json": "application/json", ".xml": "application/xml", ".py": "text/x-python; charset=utf-8",
                ".msgpack": "application/msgpack", ".npz": "application/octet-stream", ".png": "image/png",
                ".mp4": "video/mp4", ".webp": "image/webp"}


def _candidate(request: Request, candidate_id: str):
    try:
        return views.get_candidate(service_of(request).db, candidate_id)
    except views.CandidateNotFound as exc:
        raise ApiError(404, str(exc)) from None


@router.get("/{candidate_id}", response_model=m.CandidateDetail, responses=NOT_MODIFIED,
            summary="A candidate: design, MJCF XML, reward code, validation report, metrics, curve, artifacts")
def get_candidate(candidate_id: CandidateId, request: Request) -> Response:
    service = service_of(request)
    row, _ = _candidate(request, candidate_id)
    etag = make_etag("candidate", candidate_id, service.runs.version(row.run_id))
    return conditional(request, etag, lambda: views.candidate_detail(service.db, candidate_id, service.artifact_root))


@router.get("/{candidate_id}/picture", response_class=FileResponse, summary="PNG of the candidate's design",
            responses={200: {"content": {"image/png": {}}}, **NOT_MODIFIED,
                       503: {"model": m.ErrorBody, "description": "no OpenGL backend to render with"}})
def candidate_picture(candidate_id: CandidateId, request: Request) -> Response:
    row, task = _candidate(request, candidate_id)
    return picture_response(request, task, list(row.params))


@router.get("/{candidate_id}/artifacts", response_model=list[m.ArtifactInfo], summary="The candidate's files")
def list_artifacts(candidate_id: CandidateId, request: Request) -> list[m.ArtifactInfo]:
    _candidate(request, candidate_id)
    return views.artifacts(service_of(request).db, candidate_id)


@router.get("/{candidate_id}/artifacts/{name:path}", response_class=FileResponse, summary="Download one file",
            responses={200: {"content": {"application/octet-stream": {}}},
                       400: {"model": m.ErrorBody, "description": "the name is not allowed (absolute, '..', a link)"}})
def download_artifact(candidate_id: CandidateId, name: ArtifactName, request: Request) -> Response:
    service = service_of(request)
    row, _ = _candidate(request, candidate_id)
    try:
        path = resolve_artifact(service.artifact_root, row.artifact_dir, name)
    except ArtifactPathError as exc:
        raise ApiError(400, str(exc)) from None
    except ArtifactMissing as exc:
        raise ApiError(404, str(exc)) from None
    media = _MEDIA_TYPES.get(path.suffix, "application/octet-stream")
    return FileResponse(path, media_type=media, filename=path.name)
