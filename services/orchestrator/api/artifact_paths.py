"""Serving files from the artifact root without ever leaving it.

A requested name is refused when it is absolute, holds '..', a backslash, a NUL, a hidden part
(temporaries of atomic writes), or when the file it names — after resolving every symlink — is not
the very same path inside the candidate's folder (so no symlink is followed, inside or out), or is
not a regular file. The candidate's folder itself must lie inside the artifact root.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath


class ArtifactPathError(ValueError):
    """The path is not allowed (400)."""


class ArtifactMissing(LookupError):
    """Allowed, but there is no such file (404)."""


def candidate_folder(root: Path, relative_dir: str | None) -> Path:
    if not relative_dir:
        raise ArtifactMissing("this candidate has no artifact folder (it has not been trained)")
    root = root.resolve()
    folder = (root / relative_dir).resolve()
    if folder == root or not folder.is_relative_to(root):
        raise ArtifactPathError("the candidate's artifact folder lies outside the artifact root; refusing to serve it")
    return folder


def resolve_artifact(root: Path, relative_dir: str | None, name: str) -> Path:
    if not name or "\x00" in name or "\\" in name or name.startswith("/") or PurePosixPath(name).is_absolute():
        raise ArtifactPathError(f"artifact name {name!r} is not allowed: give a file name inside the candidate's "
                                "folder (no absolute path)")
    parts = PurePosixPath(name).parts
    if any(p in ("..", ".") or p.startswith(".") for p in parts):
        raise ArtifactPathError(f"artifact name {name!r} is not allowed: no '..', '.' or hidden parts")
    folder = candidate_folder(root, relative_dir)
    target = folder.joinpath(*parts)
    try:
        resolved = target.resolve(strict=True)
    except FileNotFoundError:
        raise ArtifactMissing(f"no artifact {name!r} for this candidate") from None
    except (OSError, RuntimeError) as exc:  # a symlink loop, a permission problem
        raise ArtifactPathError(f"artifact name {name!r} cannot be resolved: {type(exc).__name__}") from None
    if resolved != target or not resolved.is_relative_to(folder):
        raise ArtifactPathError(f"artifact name {name!r} is a symbolic link (or goes through one); links are not "
                                "served")
    if not resolved.is_file():
        raise ArtifactPathError(f"artifact name {name!r} is not a regular file")
    return resolved
