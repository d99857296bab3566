"""A candidate's artifact directory: atomic writes, with result.json written last as the completion marker.

Every file is written to a temporary name in the same directory and moved into place with
`os.replace`, so a reader sees either nothing or a whole file. A directory is complete exactly
when result.json exists and parses; a run killed half-way leaves no result.json (and at worst a
`.*.tmp` file, removed by the next attempt).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

from services.trainer_worker.result import CandidateResult, CurvePoint

RESULT = "result.json"
JOB = "job.json"
POLICY = "policy.msgpack"
CURVE = "curve.json"
ROLLOUT = "rollout.npz"
DESIGN = "design.xml"
REWARD = "reward.py"
TMP_SUFFIX = ".tmp"


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp creates 0600; artifacts are ordinary files
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | os.PathLike, obj: object) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=1, allow_nan=False) + "\n")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):  # not every filesystem lets a directory be opened
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def read_result(artifact_dir: str | os.PathLike) -> CandidateResult | None:
    """The completed result in `artifact_dir`, or None when the directory is not complete."""
    path = Path(artifact_dir) / RESULT
    try:
        return CandidateResult.model_validate_json(path.read_text())
    except (FileNotFoundError, ValueError):
        return None


def read_curve(artifact_dir: str | os.PathLike) -> list[CurvePoint]:
    return [CurvePoint.model_validate(p) for p in json.loads((Path(artifact_dir) / CURVE).read_text())]


def completed_result(artifact_dir: str | os.PathLike, fingerprint: str) -> CandidateResult | None:
    """The result in `artifact_dir` if it is complete and was produced by the job with `fingerprint`."""
    result = read_result(artifact_dir)
    return result if result is not None and result.fingerprint == fingerprint else None


def prepare(artifact_dir: str | os.PathLike) -> Path:
    """Make the directory ready for a fresh attempt: no stale completion marker, no temp files."""
    directory = Path(artifact_dir)
    directory.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(FileNotFoundError):
        (directory / RESULT).unlink()
    for leftover in directory.glob(f".*{TMP_SUFFIX}"):
        with contextlib.suppress(FileNotFoundError):
            leftover.unlink()
    return directory
