"""Small helpers the service tests share."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]
TOKEN = "t0ken-for-tests-7c1d9e"
TERMINAL = ("succeeded", "failed", "cancelled")


def wait_for(predicate, timeout: float = 30.0, interval: float = 0.05, what: str = "condition"):
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def children_running(parent_pid: int, module: str) -> list[int]:
    """Live processes whose parent is `parent_pid` and whose command line runs `python -m module`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[1]) == parent_pid and module.encode() in cmdline:
            found.append(int(entry.name))
    return found


def run_spec(**kw) -> dict:
    return {"task": "swimmer", "rounds": 2, "designs": 2, "rewards": 1, "budget": "smoke", "llm": "offline",
            "seed": 0, **kw}


def wait_state(client, run_id: str, states=TERMINAL, timeout: float = 60.0) -> dict:
    def check():
        body = client.get(f"/api/runs/{run_id}").json()
        return body if body["state"] in states else None

    return wait_for(check, timeout=timeout, what=f"run {run_id} to reach {states}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """`d2c serve` as a real subprocess on a free port."""

    def __init__(self, tmp: Path, env: dict[str, str], store: list[str] | None = None):
        """`store`: the `d2c serve` arguments naming the database and data folder (default: a fresh pair in tmp)."""
        self.tmp, self.env = tmp, env
        self.store = store if store is not None else ["--db", f"sqlite:///{tmp / 'd2c.sqlite'}",
                                                      "--data-dir", str(tmp / "data")]
        token = env.get("D2C_API_TOKEN")
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.starts = 0

    def start(self) -> None:
        log = open(self.tmp / f"server-{self.starts}.log", "w")
        self.starts += 1
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cli.main", "serve", *self.store, "--port", str(self.port)],
            cwd=REPO, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        try:
            wait_for(self._healthy, timeout=240, interval=0.2, what="d2c serve to answer /healthz")
        except BaseException:
            self.stop()  # never leave a server behind
            raise

    def _healthy(self) -> bool:
        assert self.proc.poll() is None, f"d2c serve exited with {self.proc.returncode}: {self.log_tail()}"
        try:
            return httpx.get(self.url + "/healthz", headers=self.headers, timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30)  # reaped: its pid is dead, not a zombie, for the next executor's check

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.kill()

    def log_tail(self) -> str:
        logs = sorted(self.tmp.glob("server-*.log"))
        return logs[-1].read_text()[-3000:] if logs else ""

    def get(self, path: str) -> dict:
        return httpx.get(self.url + path, headers=self.headers, timeout=10).json()
