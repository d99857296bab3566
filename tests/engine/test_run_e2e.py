"""One real `d2c run` on the CPU: offline agents, the reward sandbox, MJX training, outputs, resume."""

from __future__ import annotations

import json
import sqlite3

import pytest

from cli.main import main


@pytest.mark.slow
def test_d2c_run_end_to_end_and_resume(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "--task", "swimmer", "--rounds", "1", "--designs", "1", "--rewards", "1", "--budget", "smoke",
            "--llm", "offline", "--seed", "3", "--trainer", "local", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    archive = json.loads((out / "archive.json").read_text())
    (candidate,) = archive["candidates"]
    assert candidate["state"] == "succeeded" and candidate["s"] > 0 and candidate["s_3d"] >= candidate["s"] - 1e-6
    assert archive["best"] == candidate["candidate_id"] and candidate["candidate_id"] in printed
    assert archive["reliability"]["reward_programs"] == 1 and archive["candidate_budget"] == 1
    transcript = (out / "transcript.md").read_text()
    assert "## Round 1" in transcript and "### Synthesis 0" in transcript and "antithesis (control agent)" in transcript
    assert (out / "best" / "design.xml").read_text().startswith("<mujoco")
    assert "[offline]" in (out / "best" / "reward.py").read_text()
    assert (out / "best" / "policy.msgpack").stat().st_size > 0

    result_file = next((out / "candidates").rglob("result.json"))
    mtime = result_file.stat().st_mtime_ns
    with sqlite3.connect(out / "llm_ledger.sqlite") as db:
        calls = db.execute("SELECT COUNT(*) FROM llm_ledger").fetchone()[0]
    run_id = archive["run_id"]
    assert main([*argv, "--resume", run_id]) == 0
    assert result_file.stat().st_mtime_ns == mtime  # nothing trained again
    with sqlite3.connect(out / "llm_ledger.sqlite") as db:
        assert db.execute("SELECT COUNT(*) FROM llm_ledger").fetchone()[0] == calls  # no LLM call repeated
    assert main([*argv, "--resume", "run-nope"]) == 1
