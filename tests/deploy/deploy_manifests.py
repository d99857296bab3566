"""Readers for the deployment files: Dockerfiles, lock files, compose and Kubernetes YAML."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
DEPLOY = REPO / "deploy"
KUBERNETES = DEPLOY / "kubernetes"
# The two images and the Dockerfile each is built from.
IMAGES = {"debate2create/orchestrator:0.1.0": DOCKER / "orchestrator.Dockerfile",
          "debate2create/worker:0.1.0": DOCKER / "worker.Dockerfile"}
ORCHESTRATOR_IMAGE, WORKER_IMAGE = sorted(IMAGES)


def pyproject_version() -> str:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]


def dockerfile(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) in order; comments dropped, backslash continuations joined."""
    instructions: list[tuple[str, str]] = []
    pending = ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            continue
        if pending and line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        pending += line
        op, _, args = pending.partition(" ")
        instructions.append((op.upper(), args.strip()))
        pending = ""
    assert not pending, f"{path.name} ends inside a continued line"
    return instructions


def lock_pins(path: Path) -> dict[str, str]:
    """{package: version} of a uv/pip-compile lock file."""
    return {m.group(1).lower(): m.group(2)
            for m in re.finditer(r"^([A-Za-z0-9._-]+)(?:\[[^\]]*\])?==([^ \\\n]+)", path.read_text(), re.M)}


def load_yaml(path: Path) -> dict:
    with path.open() as f:
        return yaml.safe_load(f)


def compose() -> dict:
    return load_yaml(DOCKER / "compose.yaml")


def kubernetes_objects() -> list[tuple[Path, dict]]:
    """Every object of deploy/kubernetes/*.yaml except the kustomization itself."""
    objects = []
    for path in sorted(KUBERNETES.glob("*.yaml")):
        if path.name == "kustomization.yaml":
            continue
        with path.open() as f:
            objects.extend((path, doc) for doc in yaml.safe_load_all(f) if doc is not None)
    return objects


def by_kind(kind: str, name: str | None = None) -> list[dict]:
    return [doc for _, doc in kubernetes_objects() if doc["kind"] == kind and (name is None or
                                                                               doc["metadata"]["name"] == name)]


def containers_of(obj: dict) -> list[dict]:
    """Containers of a Deployment, StatefulSet or RayCluster (head and every worker group)."""
    if obj["kind"] == "RayCluster":
        spec = obj["spec"]
        templates = [spec["headGroupSpec"]["template"], *(g["template"] for g in spec["workerGroupSpecs"])]
    else:
        templates = [obj["spec"]["template"]]
    return [c for t in templates for c in t["spec"]["containers"]]


def env_of(container: dict) -> dict[str, dict]:
    """{name: the env entry} of a Kubernetes container."""
    return {e["name"]: e for e in container.get("env", [])}


def walk(node, path=()):
    """Every (path, value) of a parsed YAML tree."""
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from walk(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from walk(v, (*path, i))
