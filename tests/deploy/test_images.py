"""The two images, checked without a Docker engine: Dockerfile instructions, lock files, build
context, and the entrypoint's behaviour (run here with bash)."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from deploy_manifests import DOCKER, IMAGES, REPO, dockerfile, lock_pins, pyproject_version

SCRIPT_DIR = Path(sys.executable).parent


@pytest.mark.parametrize("tag", sorted(IMAGES))
def test_each_image_installs_the_repository_lock_with_hashes(tag):
    instructions = dockerfile(IMAGES[tag])
    froms = [args for op, args in instructions if op == "FROM"]
    args = dict(a.split("=", 1) for op, a in instructions if op == "ARG" and "=" in a)
    assert froms == ["${PYTHON_IMAGE}"]
    requires = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["requires-python"]
    lock_python = re.search(r"--python-version (\d+\.\d+)", (REPO / "requirements.lock").read_text()).group(1)
    assert args["PYTHON_IMAGE"] == f"python:{lock_python}-slim-bookworm" and requires == f">={lock_python}"

    copies = [shlex.split(a) for op, a in instructions if op == "COPY"]
    assert any("requirements.lock" in c[:-1] for c in copies), "requirements.lock is not copied in"
    runs = [a for op, a in instructions if op == "RUN"]
    installs = [cmd for run in runs for cmd in re.split(r"&&|;", run) if "pip install" in cmd]
    assert any("--require-hashes" in c and "-r requirements.lock" in c and "--no-deps" in c for c in installs)
    for command in installs:  # nothing fetched unverified: hashed locks, or the project itself from its source
        assert "--require-hashes" in command or ("--no-index" in command and command.rstrip().endswith(" .")), \
            command

    labels = dict(re.findall(r'(org\.opencontainers\.image\.\w+)="([^"]*)"', " ".join(
        a for op, a in instructions if op == "LABEL")))
    assert f"{labels['org.opencontainers.image.title']}:{labels['org.opencontainers.image.version']}" == tag
    assert labels["org.opencontainers.image.version"] == pyproject_version()
    assert f"-t {tag} ." in IMAGES[tag].read_text()  # the build command its header documents

    entrypoint = [json.loads(a) for op, a in instructions if op == "ENTRYPOINT"]
    assert entrypoint == [["/usr/local/bin/d2c-entrypoint"]]
    user = [a for op, a in instructions if op == "USER"]
    assert user == ["d2c"]  # services never run as root


def test_the_worker_adds_the_cuda_plugin_of_the_locked_jaxlib():
    instructions = dockerfile(IMAGES["debate2create/worker:0.1.0"])
    args = dict(a.split("=", 1) for op, a in instructions if op == "ARG" and "=" in a)
    main, cuda = lock_pins(REPO / "requirements.lock"), lock_pins(DOCKER / "requirements-cuda.lock")
    plugin = args["JAX_CUDA_PLUGIN_VERSION"]
    assert plugin == main["jaxlib"] == main["jax"] == cuda["jax-cuda12-plugin"] == cuda["jax-cuda12-pjrt"]
    assert "jax-cuda12-plugin 0.10.2 must equal jaxlib 0.10.2" in IMAGES["debate2create/worker:0.1.0"].read_text()
    assert {name for name in cuda if name.startswith("nvidia-cudnn")} == {"nvidia-cudnn-cu12"}
    # Built against the main lock: any package both files pin, they pin alike (here: none overlap).
    assert {n: v for n, v in cuda.items() if n in main and main[n] != v} == {}
    header = (DOCKER / "requirements-cuda.lock").read_text().splitlines()[1]
    assert "-c requirements.lock docker/requirements-cuda.in" in header and "--generate-hashes" in header
    runs = " ".join(a for op, a in instructions if op == "RUN")
    assert "--require-hashes --no-deps -r requirements-cuda.lock" in runs
    assert "^jax-cuda12-plugin==${JAX_CUDA_PLUGIN_VERSION} " in runs and "^jaxlib==${JAX_CUDA_PLUGIN_VERSION} " in runs
    assert ["d2c", "worker"] in [json.loads(a) for op, a in instructions if op == "CMD"]


@pytest.mark.parametrize("lock", ["requirements.lock", "docker/requirements-cuda.lock",
                                  "docker/requirements-build.lock"])
def test_every_locked_requirement_is_pinned_with_a_hash(lock):
    text = (REPO / lock).read_text()
    entries = re.split(r"\n(?=[A-Za-z0-9])", text.split("\n", 2)[2])
    pinned = [e for e in entries if not e.startswith("#") and e.strip()]
    assert pinned
    for entry in pinned:
        first = entry.splitlines()[0]
        assert re.match(r"^[A-Za-z0-9._-]+(\[[a-z0-9,_-]+\])?==[^ ]+ \\$", first), first
        assert re.search(r"--hash=sha256:[0-9a-f]{64}", entry), f"{first} has no sha256 hash"
    assert int(lock_pins(REPO / "docker/requirements-build.lock")["setuptools"].split(".")[0]) >= 69


def _ignored(patterns: list[str], path: str) -> bool:
    """Docker's rule: the last pattern matching the path or one of its parents decides."""
    import fnmatch

    parts = path.split("/")
    candidates = ["/".join(parts[:i]) for i in range(1, len(parts) + 1)]
    ignored = False
    for pattern in patterns:
        negate = pattern.startswith("!")
        body = pattern[1:] if negate else pattern
        if any(fnmatch.fnmatchcase(c, body) or fnmatch.fnmatchcase(c, body.removesuffix("/**"))
               or fnmatch.fnmatchcase(c, body.removeprefix("**/")) for c in candidates):
            ignored = not negate
    return ignored


@pytest.mark.parametrize("tag", sorted(IMAGES))
def test_the_build_context_is_an_allow_list_of_what_the_image_copies(tag):
    path = IMAGES[tag]
    patterns = [line.strip() for line in Path(f"{path}.dockerignore").read_text().splitlines()
                if line.strip() and not line.startswith("#")]
    copied = [src for op, a in dockerfile(path) if op == "COPY"
              for src in [w for w in shlex.split(a) if not w.startswith("--")][:-1]]
    for src in copied:
        assert (REPO / src).exists(), f"{path.name} copies {src}, which is not in the repository"
        assert not _ignored(patterns, src), f"{src} is copied but excluded from the build context"
    for inside in ("services/trainer_worker/pool.py", "shared/tasks/__init__.py", "cli/worker.py"):
        assert not _ignored(patterns, inside)
    for kept_out in (".venv/bin/python", ".git/config", "docker/secrets/postgres_password", ".cache/x",
                     "d2c-data/d2c.sqlite", "runs/a/result.json", "services/__pycache__/x.pyc", "tests/conftest.py"):
        assert _ignored(patterns, kept_out), kept_out


def test_secret_files_are_git_ignored():
    for path in ("docker/secrets/postgres_password", "deploy/kubernetes/secrets/postgres-password"):
        proc = subprocess.run(["git", "check-ignore", "-q", path], cwd=REPO)
        assert proc.returncode == 0, f"{path} would be committed"


# ---- the entrypoint ---------------------------------------------------------------------------------------
def entrypoint(tmp_path: Path, env: dict[str, str], *command: str) -> subprocess.CompletedProcess:
    base = {"PATH": f"{tmp_path / 'bin'}:{SCRIPT_DIR}:/usr/bin:/bin", "HOME": str(tmp_path)}
    return subprocess.run(["bash", str(DOCKER / "entrypoint.sh"), *command], env={**base, **env},
                          capture_output=True, text=True, timeout=60)


def test_entrypoint_turns_secret_files_into_variables(tmp_path):
    (tmp_path / "pg").write_text("pg-secret-value\n")
    (tmp_path / "token").write_text("api-token-value")
    (tmp_path / "empty").write_text("")
    proc = entrypoint(tmp_path, {"PGPASSWORD_FILE": str(tmp_path / "pg"), "D2C_API_TOKEN_FILE": str(tmp_path / "token"),
                                 "D2C_LLM__API_KEY_FILE": str(tmp_path / "empty"),
                                 "SSL_CERT_FILE": "/etc/ssl/certs/ca.pem"}, "env")
    assert proc.returncode == 0, proc.stderr
    env = dict(line.split("=", 1) for line in proc.stdout.splitlines() if "=" in line)
    assert env["PGPASSWORD"] == "pg-secret-value" and env["D2C_API_TOKEN"] == "api-token-value"
    assert not {"PGPASSWORD_FILE", "D2C_API_TOKEN_FILE", "D2C_LLM__API_KEY_FILE", "D2C_LLM__API_KEY"} & set(env)
    assert env["SSL_CERT_FILE"] == "/etc/ssl/certs/ca.pem"  # not a secret of ours: left alone
    assert "secret-value" not in proc.stderr


def test_entrypoint_refuses_ambiguous_or_missing_secret_files(tmp_path):
    (tmp_path / "pg").write_text("x")
    both = entrypoint(tmp_path, {"PGPASSWORD": "y", "PGPASSWORD_FILE": str(tmp_path / "pg")}, "true")
    assert both.returncode == 64 and "both PGPASSWORD and PGPASSWORD_FILE are set" in both.stderr
    missing = entrypoint(tmp_path, {"D2C_API_TOKEN_FILE": str(tmp_path / "nope")}, "true")
    assert missing.returncode == 64 and f"D2C_API_TOKEN_FILE={tmp_path / 'nope'} is not a readable file" in missing.stderr
    nothing = entrypoint(tmp_path, {})
    assert nothing.returncode == 64 and "no command given" in nothing.stderr


def test_entrypoint_waits_for_the_gpus_before_the_command(tmp_path):
    (tmp_path / "bin").mkdir()
    log = tmp_path / "wait.log"
    fake = tmp_path / "bin" / "d2c-wait-for-ray"
    fake.write_text(f"#!/bin/sh\necho \"$@\" >> {log}\n[ \"$2\" != 99 ]\n")
    fake.chmod(0o755)
    ok = entrypoint(tmp_path, {"D2C_WAIT_FOR_GPUS": "8", "D2C_WAIT_TIMEOUT_S": "30"}, "echo", "served")
    assert ok.returncode == 0 and ok.stdout == "served\n"
    assert log.read_text() == "--gpus 8 --timeout 30\n"
    failed = entrypoint(tmp_path, {"D2C_WAIT_FOR_GPUS": "99"}, "echo", "served")
    assert failed.returncode != 0 and failed.stdout == ""  # the service does not start without its GPUs
    assert log.read_text().splitlines()[-1] == "--gpus 99 --timeout 600"


def test_wait_for_ray_gives_up_on_an_unreachable_head(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    script = [sys.executable, str(DOCKER / "wait_for_ray.py")]
    bad = subprocess.run([*script, "--address", "ray://head:10001", "--gpus", "1"], env=env, capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "must be the GCS address HOST:PORT" in bad.stderr
    missing = subprocess.run([*script, "--gpus", "1"], env=env, capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and "--address or RAY_ADDRESS is required" in missing.stderr
    with __import__("socket").socket() as s:  # a loopback port with nothing listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    gone = subprocess.run([*script, "--address", f"127.0.0.1:{port}", "--gpus", "1", "--timeout", "2",
                           "--interval", "0.5"], env=env, capture_output=True, text=True, timeout=60)
    assert gone.returncode == 1 and f"nothing answered at 127.0.0.1:{port} within 2 s" in gone.stderr
