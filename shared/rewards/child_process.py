"""Run one command in a fresh process group with wall-time, CPU and memory limits.

The parent never hangs and never dies with the child: it polls the child (without reaping it) every
few milliseconds, measures its resident memory from /proc/<pid>/status, and on timeout or excess
memory first asks the child for a Python traceback (SIGUSR1, which the dry-run child hands to
faulthandler) and then kills the whole process group. Whatever happened comes back as a `ChildOutcome`.

The child gets a minimal environment (no provider API keys: only PATH, HOME, locale, PYTHONPATH and
JAX/XLA settings) and resource limits applied with prlimit before it is given its input on stdin, so
no input it runs can execute before the limits are in place.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import shared

PROJECT_ROOT = Path(shared.__file__).resolve().parent.parent
PASS_THROUGH = ("PATH", "HOME", "LANG", "LANGUAGE", "LC_ALL", "LC_CTYPE", "TMPDIR", "TZ", "VIRTUAL_ENV",
                "LD_LIBRARY_PATH", "CUDA_VISIBLE_DEVICES", "MUJOCO_GL")
PASS_PREFIXES = ("JAX_", "XLA_")
SECRET_MARKERS = ("KEY", "TOKEN", "SECRET", "PASSWORD", "CREDENTIAL", "AUTH")
POLL_S = 0.02
TRACEBACK_GRACE_S = 0.5
MEMORY_GRACE_S = 0.15  # short: the child may still be allocating
TAIL_BYTES = 8_192
MAX_OUTPUT_BYTES = 32 * 2**20  # RLIMIT_FSIZE: a child cannot fill the disk with output


@dataclass(frozen=True)
class ChildOutcome:
    """What happened to one child process."""

    pid: int
    returncode: int  # negative: killed by that signal
    timed_out: bool
    memory_exceeded: bool
    peak_rss_mb: float
    wall_s: float
    stdout_tail: str
    stderr_tail: str

    @property
    def signal_name(self) -> str | None:
        if self.returncode >= 0:
            return None
        try:
            return signal.Signals(-self.returncode).name
        except ValueError:
            return f"signal {-self.returncode}"


def child_environment(platform: str | None = "cpu", source: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a child that runs untrusted code: nothing that could be a credential."""
    source = dict(os.environ if source is None else source)
    env: dict[str, str] = {}
    for name, value in source.items():
        allowed = name in PASS_THROUGH or name.startswith(PASS_PREFIXES)
        if allowed and not any(marker in name.upper() for marker in SECRET_MARKERS):
            env[name] = value
    env.setdefault("PATH", "/usr/bin:/bin")
    paths = [str(PROJECT_ROOT), *[p for p in source.get("PYTHONPATH", "").split(os.pathsep) if p]]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    env["PYTHONNOUSERSITE"] = "1"
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    env["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    if platform:
        env["JAX_PLATFORMS"] = platform
    return env


def rss_mb(pid: int) -> float:
    """Resident memory of a live process in MiB (0 once it is gone)."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError, PermissionError, ValueError):
        pass
    return 0.0


def process_group_members(pgid: int) -> list[int]:
    """Pids of live processes in process group `pgid` (read from /proc; zombies included)."""
    members = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", encoding="ascii", errors="replace") as f:
                stat = f.read()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2:].split()
        if len(fields) > 2 and int(fields[2]) == pgid:
            members.append(int(entry))
    return members


def _tail(path: Path) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - TAIL_BYTES))
            return f.read().decode("utf-8", errors="replace")
    except OSError:
        return ""


def _killpg(pgid: int, sig: int = signal.SIGKILL) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _apply_limits(pid: int, cpu_s: int, data_bytes: int | None) -> None:
    limits = [(resource.RLIMIT_CPU, (cpu_s, cpu_s + 5)), (resource.RLIMIT_CORE, (0, 0)),
              (resource.RLIMIT_FSIZE, (MAX_OUTPUT_BYTES, MAX_OUTPUT_BYTES))]
    if data_bytes is not None:
        limits.append((resource.RLIMIT_DATA, (data_bytes, data_bytes)))
    for which, value in limits:
        resource.prlimit(pid, which, value)


def _exited(pid: int) -> bool:
    """True once the child has exited (it stays a zombie, so its process group still exists)."""
    return os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None


def run_limited(argv: list[str], *, stdin: bytes, workdir: Path, timeout_s: float, memory_mb: int, cpu_s: int,
                env: dict[str, str], data_limit: bool = True) -> ChildOutcome:
    """Run `argv` in its own session under the limits; feed `stdin` once the limits are set.

    `data_limit` also sets RLIMIT_DATA (2 x memory_mb) as a backstop against allocations faster than the
    RSS poll; it is safe for JAX on CPU (RLIMIT_AS is not: XLA reserves large virtual ranges).
    """
    stdout_path, stderr_path = workdir / "child.stdout", workdir / "child.stderr"
    start = time.monotonic()
    with open(stdout_path, "wb") as out, open(stderr_path, "wb") as err:
        proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=out, stderr=err, cwd=workdir, env=env,
                                start_new_session=True, close_fds=True)
    pid = proc.pid
    timed_out = memory_exceeded = False
    peak = 0.0
    try:
        try:
            _apply_limits(pid, cpu_s, 2 * memory_mb * 2**20 if data_limit else None)
            proc.stdin.write(stdin)  # type: ignore[union-attr]
            proc.stdin.close()  # type: ignore[union-attr]
        except (BrokenPipeError, ProcessLookupError, OSError):
            if not _exited(pid):
                raise
        while not _exited(pid):
            rss = rss_mb(pid)
            peak = max(peak, rss)
            if rss > memory_mb:
                memory_exceeded = True
            elif time.monotonic() - start > timeout_s:
                timed_out = True
            if memory_exceeded or timed_out:
                _ask_for_traceback(pid, MEMORY_GRACE_S if memory_exceeded else TRACEBACK_GRACE_S)
                break
            time.sleep(POLL_S)
    finally:
        _killpg(pid)  # the leader is at most a zombie here, so its group id is still ours
        proc.wait()
    return ChildOutcome(pid=pid, returncode=proc.returncode, timed_out=timed_out, memory_exceeded=memory_exceeded,
                        peak_rss_mb=round(peak, 1), wall_s=round(time.monotonic() - start, 2),
                        stdout_tail=_tail(stdout_path), stderr_tail=_tail(stderr_path))


def _ask_for_traceback(pid: int, grace_s: float) -> None:
    """SIGUSR1 makes the dry-run child's faulthandler print where it is; give it a moment, no more."""
    try:
        os.kill(pid, signal.SIGUSR1)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline and not _exited(pid):
        time.sleep(POLL_S)
