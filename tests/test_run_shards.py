"""The two-process runner of `make test` / `make test-all` (tests/run_shards.py)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import run_shards

REPO = Path(__file__).resolve().parents[1]
RAY_USE = re.compile(r"^\s*(import ray|from ray\b|.*\bstart_local_ray\(|.*\bray\.init\()", re.M)


def _test_files(paths: list[str]) -> set[Path]:
    files: set[Path] = set()
    for path in (REPO / p for p in paths if not p.startswith("-")):
        files |= set(path.rglob("test_*.py")) if path.is_dir() else {path}
    return files


def test_the_halves_split_the_suite_between_them_and_pass_the_arguments_on():
    commands = run_shards.shard_commands(["-q", "-m", "not slow"])
    trainers, rest = (commands[name][3:-3] for name in ("trainers", "rest"))
    assert commands["trainers"][-3:] == commands["rest"][-3:] == ["-q", "-m", "not slow"]
    ignored = {REPO / a.removeprefix("--ignore=") for a in trainers if a.startswith("--ignore=")}
    in_trainers, in_rest = _test_files(trainers) - ignored, _test_files(rest)
    assert not in_trainers & in_rest  # no test runs twice ...
    assert in_trainers | in_rest == set((REPO / "tests").rglob("test_*.py"))  # ... and none is left out
    # Every test that starts a Ray runtime is in the trainers half (two runtimes never run at once).
    ray_users = {p for p in (REPO / "tests").rglob("*.py")
                 if p.name != Path(__file__).name and RAY_USE.search(p.read_text())}
    ray_tests = {p for p in ray_users if p.name.startswith("test_")}
    assert ray_tests and ray_tests <= in_trainers, ray_tests - in_trainers


def test_the_status_is_the_failing_half_s_and_no_tests_counts_as_passed(monkeypatch, capsys, tmp_path):
    def commands(args):
        return {"trainers": [sys.executable, "-c", "print('one'); raise SystemExit(5)"],
                "rest": [sys.executable, "-c", "print('two'); raise SystemExit(3)"]}

    monkeypatch.setattr(run_shards, "shard_commands", commands)
    assert run_shards.run([], logs=tmp_path) == 3
    out = capsys.readouterr().out
    assert "[trainers] one" in out and "[rest] two" in out
    assert "trainers: passed in 0 min" in out and "rest: FAILED (exit 3) in 0 min" in out
    assert (tmp_path / "rest.log").read_text() == "two\n"
    monkeypatch.setattr(run_shards, "shard_commands", lambda args: {"trainers": [sys.executable, "-c", "pass"]})
    assert run_shards.run([], serial=True, logs=tmp_path) == 0
