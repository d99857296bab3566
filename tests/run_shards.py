"""Run the suite as two pytest processes at once (`make test`, `make test-all`).

XLA compiles a program on one core, and compiling is most of this suite's time, so one pytest process
leaves the second core of a two-core machine idle for most of a run. Two processes, each with a fixed
half of the suite, finish in a little over half the time. The halves are folders, chosen so that
every session fixture is used by one half only (no program is compiled twice) and every test that
starts a Ray runtime is in the same half (two private runtimes never compete for the two cores):

- `trainers`: tests/batched, tests/trainer, tests/deploy (the trainers, Ray, the cluster);
- `rest`: everything else (the engine, the service, the gateway, rewards, tasks, reports, ...).

Both share the suite's persistent JAX cache (tests/conftest.py). Each half's output is streamed with
its name in front and kept in full in .cache/test-logs/<half>.log. The exit status is the first
failing half's (no tests collected counts as passed: a marker expression may select none of a half).

    python tests/run_shards.py [--serial] [pytest arguments...]
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TRAINER_FOLDERS = ("tests/batched", "tests/trainer", "tests/deploy")
NO_TESTS_COLLECTED = 5


def shard_commands(pytest_args: list[str]) -> dict[str, list[str]]:
    """The pytest command of each half: the trainer folders, and the suite without them."""
    base = [sys.executable, "-m", "pytest"]
    rest = ["tests", *[f"--ignore={folder}" for folder in TRAINER_FOLDERS]]
    return {"trainers": [*base, *TRAINER_FOLDERS, *pytest_args], "rest": [*base, *rest, *pytest_args]}


def _stream(name: str, proc: subprocess.Popen, log: Path, lock: threading.Lock) -> None:
    with log.open("w", encoding="utf-8") as out:
        for line in proc.stdout:  # type: ignore[union-attr]
            out.write(line)
            with lock:
                sys.stdout.write(f"[{name}] {line}")
                sys.stdout.flush()


def run(pytest_args: list[str], serial: bool = False, logs: Path = REPO / ".cache" / "test-logs") -> int:
    logs.mkdir(parents=True, exist_ok=True)
    commands = shard_commands(pytest_args)
    procs: dict[str, subprocess.Popen] = {}
    threads: list[threading.Thread] = []
    lock = threading.Lock()
    started: dict[str, float] = {}
    ended: dict[str, float] = {}

    def stop_all(signum, _frame):  # CI's timeout or ^C: no half outlives the runner
        for proc in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop_all)
    signal.signal(signal.SIGINT, stop_all)
    for name, command in commands.items():
        started[name] = time.monotonic()
        proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                bufsize=1, start_new_session=True)
        procs[name] = proc
        thread = threading.Thread(target=_stream, args=(name, proc, logs / f"{name}.log", lock), daemon=True)
        thread.start()
        threads.append(thread)
        if serial:
            proc.wait()
            thread.join()
            ended[name] = time.monotonic()
    for name, proc in procs.items():
        proc.wait()
        ended.setdefault(name, time.monotonic())
    for thread in threads:
        thread.join()
    status = 0
    for name, proc in procs.items():
        code = 0 if proc.returncode == NO_TESTS_COLLECTED else proc.returncode
        minutes, seconds = divmod(int(ended[name] - started[name]), 60)
        print(f"{name}: {'passed' if code == 0 else f'FAILED (exit {code})'} in {minutes} min {seconds:02d} s "
              f"(log: {logs / f'{name}.log'})")
        status = status or code
    return status


def main(argv: list[str]) -> int:
    serial = "--serial" in argv
    return run([a for a in argv if a != "--serial"], serial=serial)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
