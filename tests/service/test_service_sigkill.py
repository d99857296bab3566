"""Durability: `d2c serve` killed with SIGKILL mid-round, twice, and started again on the same SQLite file.

The run continues and completes; no candidate is lost or trained twice, no LLM call is repeated (the
response cache answers what was asked before the kill). The first kill lands while round 1's second
candidate trains; the second while round 2's reward programs are in the sandbox's dry run (their
answers are cached, their ledger entries not yet written). Training is the scripted trainer
(tests/service/scripted_trainer.py, via D2C_TRAINER_FACTORY), 2.5 s per candidate, so the kill
points are reliable and the test stays short; everything else — gateway, offline LLM, reward
sandbox with dry run, database, executor, recovery — is the real service.
"""

from __future__ import annotations

import json
import os
import sqlite3
from collections import Counter

import httpx
import pytest
from service_helpers import REPO, Server, children_running, run_spec, wait_for

pytestmark = pytest.mark.slow


def test_sigkill_mid_round_then_restart_finishes_the_run_without_repeating_work(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "tests" / "service"), str(REPO)]),
           "D2C_TRAINER_FACTORY": "scripted_trainer:make_trainer", "D2C_TEST_TRAIN_DELAY_S": "2.5",
           "D2C_TEST_TRAIN_LOG": str(tmp_path / "train.log"), "D2C_POLL_INTERVAL_S": "0.2",
           "D2C_REWARD_DRY_RUN": "true", "MUJOCO_GL": "egl"}
    env.pop("D2C_API_TOKEN", None)
    server = Server(tmp_path, env)
    server.start()
    try:
        run_id = httpx.post(server.url + "/api/runs", json=run_spec(rounds=2, designs=2, rewards=1, robustness="off"),
                            timeout=10).json()["id"]

        # Kill 1: round 1, one candidate stored, the next one in the trainer.
        def mid_training():
            states = Counter(c["state"] for c in server.get(f"/api/runs/{run_id}/archive")["candidates"])
            return states["succeeded"] == 1 and states["training"] == 1
        wait_for(mid_training, timeout=120, interval=0.1, what="round 1 half trained")
        server.kill()
        server.start()

        # Kill 2: round 2's reward programs answered (cached) and in their dry run.
        def round2_rewards():
            progress = server.get(f"/api/runs/{run_id}")["progress"]
            return progress["round"] == 2 and progress["phase"] == "reward"
        wait_for(round2_rewards, timeout=120, interval=0.1, what="round 2's reward phase")
        # Offline answers are cached within milliseconds; kill while a program is in its dry run's child.
        wait_for(lambda: children_running(server.proc.pid, "shared.rewards.dry_run_child"), timeout=120,
                 interval=0.02, what="a reward dry run of round 2 to be running")
        server.kill()
        server.start()

        run = wait_for(lambda: (r := server.get(f"/api/runs/{run_id}"))["state"] in ("succeeded", "failed") and r,
                       timeout=240, interval=0.3, what="the run to finish")
        assert run["state"] == "succeeded", run["error"]
        assert run["executions"] == 3 and run["progress"]["candidates_done"] == 4
        archive = server.get(f"/api/runs/{run_id}/archive")["candidates"]
    finally:
        server.stop()

    # No candidate lost: four rows, four results on disk.
    assert sorted(c["state"] for c in archive) == ["succeeded"] * 4
    results = sorted((tmp_path / "data" / "artifacts").glob(f"{run_id}/*/result.json"))
    assert [p.parent.name for p in results] == sorted(c["id"] for c in archive)
    # No candidate trained twice: each finished once; only the one in the trainer at kill 1 started again.
    log = [line.split() for line in (tmp_path / "train.log").read_text().splitlines()]
    done = Counter(cid for kind, cid, _ in log if kind == "done")
    started = Counter(cid for kind, cid, _ in log if kind == "start")
    assert done == Counter({c["id"]: 1 for c in archive})
    assert sorted(started.values()) == [1, 1, 1, 2] and started[f"{run_id}-r1-d1-w0"] == 2
    pids = list(dict.fromkeys(pid for _, _, pid in log))
    assert len(pids) == 3  # round 1 by the first two lives of the service, round 2 by the third
    assert [cid for kind, cid, pid in log if pid == pids[2] and kind == "done"] == [f"{run_id}-r2-d0-w0",
                                                                                    f"{run_id}-r2-d1-w0"]

    with sqlite3.connect(tmp_path / "d2c.sqlite") as db:
        calls = db.execute("SELECT round, phase, request_index, attempt, cache_hit, cache_key FROM llm_calls "
                           "WHERE run_id = ?", (run_id,)).fetchall()
        recoveries = [json.loads(d) for (d,) in db.execute(
            "SELECT data FROM events WHERE run_id = ? AND kind = 'state' ORDER BY id", (run_id,))]
    fresh = [c for c in calls if not c[4]]
    assert len({c[5] for c in fresh}) == len(fresh), "an LLM request was sent twice"
    replayed = [c for c in calls if c[4]]
    # Kill 2 came after round 2's reward answers were cached and before their ledger entries: the restarted
    # service got them from the cache (cache_hit), the provider was not asked again.
    assert replayed and {(r, p) for r, p, *_ in replayed} == {(2, "reward")}
    assert not {c[5] for c in replayed} & {c[5] for c in fresh}
    assert len({(r, p, i) for r, p, i, a, _, _ in calls if a == 0}) == 28  # every request of both rounds
    assert sum(1 for e in recoveries if e.get("reason") == "its executor stopped") == 2
