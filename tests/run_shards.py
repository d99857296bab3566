"""Run the suite as two pytest processes at once (`make test`, `make test-all`).

XLA compiles a program on one core, and compiling is most of this suite's time, so one pytest process
leaves the second core of a two-core machine idle for most of a run. Two processes, each with a fixed
half of the suite, finish in a little over half the time. The halves are folders, chosen so that
every session fixture is used by one half only (no program is compiled twice) and every test that
starts a Ray runtime is in the same half (two private runtimes never compete for the two cores):

- `trainers`: tests/batched, tests/trainer, tests/deploy (the trainers, Ray, the cluster);
- `rest`: everything else (the engine, the service, the gateway, rewards, tasks, reports, ...), and
  the segment tests of tests/batched (MOVED_TO_REST), which even the halves out.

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
# Moved to the other half to even the two out (measured: the trainer folders are most of the slow tier);
# each uses no Ray and no session fixture of the trainer folders beyond cheap factories.
MOVED_TO_REST = ("tests/batched/test_segments.py",)
NO_TESTS_COLLECTED = 5


def _rest_paths() -> list[str]:
    """The suite's top-level folders and test files, the trainer folders excepted, and the moved files."""
    tests = REPO / "tests"
    entries = [p for p in sorted(tests.iterdir())
               if (p.is_dir() and any(p.glob("test_*.py"))) or (p.name.startswith("test_") and p.suffix == ".py")]
    return [*[p.relative_to(REPO).as_posix() for p in entries if p.relative_to(REPO).as_posix() not in TRAINER_FOLDERS],
            *MOVED_TO_REST]


def shard_commands(pytest_args: list[str]) -> dict[str, list[str]]:
    """The pytest command of each half: the trainer folders, and the rest of the suite."""
    base = [sys.executable, "-m", "pytest"]
    trainers = [*TRAINER_FOLDERS, *[f"--ignore={path}" for path in MOVED_TO_REST]]
    return {"trainers": [*base, *trainers, *pytest_args], "rest": [*base, *_rest_paths(), *pytest_args]}


def _stream(name: str, proc: subprocess.Popen, log: Path, lock: threading.Lock, ended: dict[str, float]) -> None:
    with log.open("w", encoding="utf-8") as out:
        for line in proc.stdout:  # type: ignore[union-attr]
            out.write(line)
            with lock:
                sys.stdout.write(f"[{name}] {line}")
                sys.stdout.flush()
    proc.wait()
    ended[name] = time.monotonic()  # each half's own time, whichever ends first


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
        thread = threading.Thread(target=_stream, args=(name, proc, logs / f"{name}.log", lock, ended),
                                  daemon=True)
        thread.start()
        threads.append(thread)
        if serial:
            thread.join()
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
