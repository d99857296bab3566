"""`d2c worker`: join this machine to an existing Ray cluster as trainer capacity (its GPUs and CPUs).

A Python process cannot offer its machine's resources to a Ray cluster: `ray.init(address=...)`
connects a *driver*, which schedules work but contributes no CPUs or GPUs. Only a raylet does, and
`ray start --address ADDR` is the supported way to run one. So this command prepares the node and
then becomes `ray start --address ADDR --block` (exec: the same PID, so a container runtime's
SIGTERM reaches Ray directly and stops the node cleanly):

- resources: `--num-gpus` (default: the GPUs this machine has: CUDA_VISIBLE_DEVICES if set, else
  `nvidia-smi`), `--num-cpus` (default: Ray's own count, which honours container CPU limits), and
  node labels (`d2c-role=trainer`, `d2c-version=...`, plus any `--label`);
- environment: an allowlist (services.trainer_worker.worker_env: what training needs, Ray's own RAY_*
  settings and the cluster token, plus any `--pass-env NAME`), never a copy of this shell's: the
  raylet and every trainer process on this node inherit exactly that, not even a credential under an
  unforeseen name (D2C_DATABASE_URL, MYCOMPANY_CREDS) in their initial environment block (a trainer
  pool's own scrubbing cannot reach a node started elsewhere); XLA_PYTHON_CLIENT_PREALLOCATE defaults
  to false (one trainer actor per GPU allocates on demand);
- the cluster token: Ray refuses to start a node without the cluster's authentication token
  (services.trainer_worker.cluster_token); it comes from RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH,
  `--auth-token-file` or ~/.ray/auth_token, and a missing one is a usage error naming all four
  before anything starts (unless RAY_AUTH_MODE=disabled);
- `--no-block` starts the node in the background and returns (Ray cluster launcher start commands
  must return); `--dry-run` prints the command and the environment changes as JSON and starts
  nothing.

The orchestrator's RayTrainerPool then places one trainer actor per GPU of the whole cluster.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from cli.main import Parser, UsageError
from services.trainer_worker import cluster_token

DEFAULT_LABELS = {"d2c-role": "trainer"}
NODE_ENV_DEFAULTS = {"XLA_PYTHON_CLIENT_PREALLOCATE": "false", "MUJOCO_GL": "egl"}
# Kubernetes label syntax, as Ray checks it: an optional DNS-subdomain prefix and "/", then a name.
_LABEL_NAME = r"[A-Za-z0-9]([A-Za-z0-9_.-]{0,61}[A-Za-z0-9])?"
_LABEL_KEY = re.compile(rf"^([a-z0-9]([a-z0-9.-]{{0,251}}[a-z0-9])?/)?{_LABEL_NAME}$")
_LABEL_VALUE = re.compile(rf"^({_LABEL_NAME})?$")
_NO_DEVICES = {"", "-1", "none", "nodevfiles", "void"}


def register(subparsers) -> None:
    p = subparsers.add_parser("worker", help="join this machine's GPUs/CPUs to a Ray cluster as trainer capacity "
                                             "(runs `ray start --address ADDR --block`)")
    add_arguments(p)
    p.set_defaults(handler=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--address", help="the cluster's GCS address HOST:PORT, e.g. ray-head:6379 [RAY_ADDRESS]")
    p.add_argument("--num-gpus", type=int, help="GPUs this node offers (default: CUDA_VISIBLE_DEVICES if set, "
                                                "else the GPUs nvidia-smi lists, else 0)")
    p.add_argument("--num-cpus", type=int, help="CPUs this node offers (default: Ray's count, container limits "
                                                "included)")
    p.add_argument("--object-store-memory", type=int, metavar="BYTES", help="Ray object store size (default: Ray's)")
    p.add_argument("--node-ip-address", metavar="IP", help="the address other nodes reach this one at "
                                                           "(default: Ray's choice)")
    p.add_argument("--temp-dir", help="Ray's session directory on this node (default: Ray's, /tmp/ray)")
    p.add_argument("--label", action="append", default=[], metavar="KEY=VALUE",
                   help="extra node label (Kubernetes label syntax); repeatable")
    p.add_argument("--auth-token-file", metavar="PATH",
                   help="file holding the cluster's Ray authentication token (sets RAY_AUTH_TOKEN_PATH for the "
                        "node; default: RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH or ~/.ray/auth_token)")
    p.add_argument("--pass-env", action="append", default=[], metavar="NAME",
                   help="let the node (and its trainers) see this environment variable besides the allowlist; "
                        "repeatable; credential-looking names are refused")
    p.add_argument("--no-block", dest="block", action="store_false",
                   help="start the node in the background and return (cluster-launcher start commands)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the `ray start` command and the environment changes as JSON; start nothing")


@dataclass
class NodePlan:
    """What `d2c worker` runs: the `ray start` argv and the node's environment."""

    argv: list[str]
    env: dict[str, str]
    address: str
    num_gpus: int
    gpu_source: str
    num_cpus: int | None
    labels: dict[str, str]
    removed_secrets: list[str] = field(default_factory=list)  # credential-looking names left out
    removed_other: int = 0  # other variables outside the allowlist left out (names not reported)
    env_defaults: dict[str, str] = field(default_factory=dict)
    block: bool = True
    token_source: str | None = None  # where the cluster token comes from (never its value); None: auth disabled

    def summary(self) -> dict:
        """JSON-ready; never holds a secret value (only the names that were removed)."""
        return {"argv": self.argv, "address": self.address, "num_gpus": self.num_gpus, "gpu_source": self.gpu_source,
                "num_cpus": self.num_cpus, "labels": self.labels, "block": self.block,
                "removed_secrets": self.removed_secrets, "removed_other": self.removed_other,
                "env_defaults": self.env_defaults,
                "token_source": self.token_source}


def parse_address(text: str | None) -> str:
    """HOST:PORT of the cluster's GCS (the head's `--port`, 6379 by default)."""
    if not text or not text.strip():
        raise UsageError("--address is required (or set RAY_ADDRESS): the Ray head's HOST:PORT, e.g. ray-head:6379")
    text = text.strip()
    if "://" in text:
        raise UsageError(f"--address {text!r}: a node joins through the GCS address HOST:PORT (port 6379 by "
                         "default), not a Ray Client or dashboard URL")
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise UsageError(f"--address {text!r} must be HOST:PORT with a port in 1..65535, e.g. ray-head:6379")
    return text


def count_visible_devices(value: str) -> int:
    """GPUs named by a CUDA_VISIBLE_DEVICES value ("0,1", UUIDs or MIG ids); "", "-1", "NoDevFiles" mean none."""
    if value.strip().lower() in _NO_DEVICES:
        return 0
    return len([item for item in value.split(",") if item.strip()])


def detect_gpus(environ: Mapping[str, str]) -> tuple[int, str]:
    """(number of GPUs this node has, where the number came from): CUDA_VISIBLE_DEVICES if set, else the
    GPUs `nvidia-smi` (on environ's PATH) lists, else 0."""
    visible = environ.get("CUDA_VISIBLE_DEVICES")
    if visible is not None:
        return count_visible_devices(visible), "CUDA_VISIBLE_DEVICES"
    smi = shutil.which("nvidia-smi", path=environ.get("PATH"))
    if not smi:
        return 0, "no nvidia-smi"
    try:
        proc = subprocess.run([smi, "--query-gpu=uuid", "--format=csv,noheader"], capture_output=True, text=True,
                              timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise UsageError(f"{smi} could not list GPUs ({exc}); pass --num-gpus N to say how many this node "
                         "offers") from None
    if proc.returncode != 0:
        detail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        raise UsageError(f"{smi} failed with exit code {proc.returncode} ({detail[0]}); pass --num-gpus N "
                         "to say how many GPUs this node offers")
    return len([line for line in proc.stdout.splitlines() if line.strip().startswith("GPU-")]), "nvidia-smi"


def parse_labels(items: Sequence[str], version: str) -> dict[str, str]:
    labels = {**DEFAULT_LABELS, "d2c-version": version}
    for item in items:
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key:
            raise UsageError(f"--label expects KEY=VALUE, got {item!r}")
        if not _LABEL_KEY.match(key) or key.startswith("ray.io/"):
            raise UsageError(f"--label {item!r}: key {key!r} must be a Kubernetes label key ([prefix/]name of "
                             "letters, digits, '-', '_', '.'; at most 63 characters; not under ray.io/)")
        if "," in value or not _LABEL_VALUE.match(value):
            raise UsageError(f"--label {item!r}: value {value!r} must be at most 63 letters, digits, '-', '_', "
                             "'.', starting and ending with a letter or digit")
        labels[key] = value
    return labels


def _package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("debate2create")
    except PackageNotFoundError:
        return "unknown"


def ray_executable() -> str:
    """The `ray` command of this interpreter's environment (its Ray must be the cluster's version)."""
    from services.trainer_worker.ray_runtime import RayRuntimeError
    from services.trainer_worker.ray_runtime import ray_executable as beside_this_python

    try:
        return beside_this_python()
    except RayRuntimeError as exc:
        raise UsageError(str(exc)) from None


def node_environment(environ: Mapping[str, str], pass_env: Sequence[str] = ()
                     ) -> tuple[dict[str, str], list[str], dict[str, str]]:
    """(the node's environment: the allowlist of services.trainer_worker.worker_env with Ray's own settings,
    the credential-looking names left out, the defaults added)."""
    from services.trainer_worker import secret_env, worker_env

    try:
        env = worker_env.trainer_environment(environ, extra=pass_env, ray_node=True)
    except ValueError as exc:
        raise UsageError(f"--pass-env: {exc}") from None
    removed = [name for name in worker_env.removed_names(environ, env)
               if secret_env.is_secret_name(name) or worker_env.looks_like_credential(name)]
    added = {name: value for name, value in NODE_ENV_DEFAULTS.items() if name not in env}
    env.update(added)
    return env, removed, added


def plan(args: argparse.Namespace, environ: Mapping[str, str] | None = None) -> NodePlan:
    """The `ray start` command and environment for these arguments (nothing is started)."""
    environ = os.environ if environ is None else environ
    address = parse_address(args.address or environ.get("RAY_ADDRESS"))
    for flag in ("num_gpus", "num_cpus", "object_store_memory"):
        value = getattr(args, flag)
        if value is not None and value < 0:
            raise UsageError(f"--{flag.replace('_', '-')} {value} must be 0 or more")
    if args.num_gpus is not None:
        num_gpus, source = args.num_gpus, "--num-gpus"
    else:
        num_gpus, source = detect_gpus(environ)
    labels = parse_labels(args.label, _package_version())
    env, removed, added = node_environment(environ, getattr(args, "pass_env", ()))
    other = len(set(environ) - set(env) - set(removed))
    if args.auth_token_file:
        env[cluster_token.TOKEN_PATH_ENV] = str(Path(args.auth_token_file).expanduser().resolve())
        env.pop(cluster_token.TOKEN_ENV, None)  # the file named on the command line wins
    try:
        token = cluster_token.require_token(env, role="this node")
    except cluster_token.ClusterTokenError as exc:
        raise UsageError(str(exc)) from None
    argv = [ray_executable(), "start", f"--address={address}", f"--num-gpus={num_gpus}",
            f"--labels={','.join(f'{k}={v}' for k, v in labels.items())}", "--disable-usage-stats"]
    if args.num_cpus is not None:
        argv.append(f"--num-cpus={args.num_cpus}")
    if args.object_store_memory is not None:
        argv.append(f"--object-store-memory={args.object_store_memory}")
    if args.node_ip_address:
        argv.append(f"--node-ip-address={args.node_ip_address}")
    if args.temp_dir:
        argv.append(f"--temp-dir={args.temp_dir}")
    if args.block:
        argv.append("--block")
    return NodePlan(argv=argv, env=env, address=address, num_gpus=num_gpus, gpu_source=source,
                    num_cpus=args.num_cpus, labels=labels, removed_secrets=removed, removed_other=other, env_defaults=added,
                    block=args.block, token_source=token.variable if token else None)


def run(args: argparse.Namespace) -> int:
    node = plan(args)
    if args.dry_run:
        sys.stdout.write(json.dumps(node.summary()) + "\n")
        return 0
    cpus = "Ray's count of" if node.num_cpus is None else str(node.num_cpus)
    removed = ", ".join(node.removed_secrets) or "none"
    removed += f"; {node.removed_other} other variables outside the allowlist" if node.removed_other else ""
    print(f"d2c worker: joining {node.address} with {node.num_gpus} GPUs ({node.gpu_source}) and {cpus} CPUs; labels "
          f"{node.labels}; cluster token from {node.token_source or 'nowhere (RAY_AUTH_MODE=disabled)'}; secret "
          f"variables kept out of the node: {removed}", file=sys.stderr, flush=True)
    if node.block:
        os.execve(node.argv[0], node.argv, node.env)  # never returns: `ray start --block` takes over this PID
    return subprocess.run(node.argv, env=node.env).returncode


def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="d2c worker", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except UsageError as exc:
        print(f"d2c worker: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
