"""The batched and local trainers: training in a trainer process, never in the caller's.

One BatchedTrainer (one trainer process) serves the module: a first round of two swimmer candidates
compiles the width-2 program once, and every later call reuses it (in the same process) or loads it
from the module's fresh persistent compilation cache (in a fresh process). The swimmer at the smoke
budget is the cheapest program there is; the compile counts are exact because the cache starts empty.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest
from waiting import wait_for

from services.trainer_worker import artifacts
from services.trainer_worker.trainers import BatchedTrainer, LocalTrainer, TrainerSettings

TASK = "swimmer"




def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state == "Z"


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("jax-cache-trainers")


@pytest.fixture(scope="module")
def designs():
    from shared.tasks import get_task

    # Near the stock body: the published best swimmer diverges at the smoke budget (docs/batched-training.md).
    stock = list(get_task(TASK).design_space.default)
    return [stock, [0.9, 1.0, 1.1, 0.1, 0.1, 0.1], [1.1, 0.9, 1.0, 0.09, 0.1, 0.11]]


@pytest.fixture(scope="module")
def swimmer_jobs(smoke_job, designs, tmp_path_factory):
    """`swimmer_jobs(prefix, seeds, **fields)`: smoke-budget swimmer jobs, the i-th with designs[i % 3]."""
    root = tmp_path_factory.mktemp("trainers")

    def make(prefix: str, seeds, **fields):
        return [smoke_job(TASK, seed, root / f"{prefix}{i}", candidate_id=f"{prefix}{i}",
                          params=designs[i % len(designs)], **fields) for i, seed in enumerate(seeds)]

    return make


@pytest.fixture(scope="module")
def trainer(cache_dir):
    with BatchedTrainer(TrainerSettings(compilation_cache_dir=str(cache_dir))) as trainer:
        yield trainer


def _submit(trainer, jobs):
    started, events = [], []
    results = {r.candidate_id: r for r in trainer.submit(jobs, on_start=lambda c, w: started.append((c, w)),
                                                          progress=events.append)}
    return {"results": results, "started": started, "events": events, "status": trainer.status()[0],
            "pid": trainer.pid}


@pytest.fixture(scope="module")
def first_round(trainer, swimmer_jobs):
    return _submit(trainer, swimmer_jobs("a", [0, 1]))


@pytest.mark.slow
def test_a_round_trains_as_one_program_in_a_trainer_process(first_round):
    results = first_round["results"]
    assert set(results) == {"a0", "a1"}
    for r in results.values():
        assert (r.status, r.attempts, r.worker) == ("ok", 1, "batched-0"), r.error
        timing = r.result.timing
        assert (timing.compiles, timing.cache_loads, timing.batch_width, timing.batch_candidates) == (1, 0, 2, 2)
        assert r.result.device["trainer"] == "batched_ppo"
        assert artifacts.read_result(r.artifact_dir) == r.result
    assert results["a0"].result.timing.call_id == results["a1"].result.timing.call_id  # one program call
    assert first_round["pid"] not in (None, os.getpid())  # the training ran in the trainer process
    assert sorted(first_round["started"]) == [("a0", "batched-0"), ("a1", "batched-0")]
    phases = {cid: [e.phase for e in first_round["events"] if e.candidate_id == cid] for cid in results}
    assert phases == {cid: ["compiling", "training", "writing", "done"] for cid in results}
    # XLA compiled the program (no cache served it): the events say so once it is ready, not while compiling
    assert {e.phase: e.cache_hit for e in first_round["events"]} == {"compiling": None, "training": False,
                                                                      "writing": False, "done": False}
    written = next(e for e in first_round["events"] if e.phase == "writing")
    assert written.steps == results[written.candidate_id].result.steps.actual and written.steps_per_second > 0
    status = first_round["status"]
    assert (status.id, status.kind, status.busy, status.candidate_ids) == ("batched-0", "batched", False, [])
    assert (status.compiles, status.cache_loads, status.batches, status.batch_width) == (1, 0, 1, 2)
    assert status.last_batch_train_time_s == pytest.approx(results["a0"].result.timing.train_time_s)
    assert status.pid == first_round["pid"]


@pytest.mark.slow
def test_the_next_round_reuses_the_compiled_program(trainer, first_round, swimmer_jobs):
    second = _submit(trainer, swimmer_jobs("b", [2, 3]))  # new designs and seeds, same program
    assert second["pid"] == first_round["pid"]  # the process was kept
    for r in second["results"].values():
        assert r.status == "ok", r.error
        assert (r.result.timing.compiles, r.result.timing.cache_loads) == (0, 0)
    assert {e.cache_hit for e in second["events"] if e.phase == "training"} == {True}  # this process's program
    assert second["results"]["b0"].result.s != first_round["results"]["a0"].result.s
    assert (second["status"].compiles, second["status"].batches) == (1, 2)


@pytest.mark.slow
def test_a_time_limit_ends_the_batch_and_the_next_call_works(trainer, first_round, swimmer_jobs):
    old_pid = trainer.pid
    started = time.monotonic()
    # Three candidates: a width-3 program, a new compilation that takes far longer than the limit.
    results = list(trainer.submit(swimmer_jobs("t", [4, 5, 6], timeout_s=5)))
    waited = time.monotonic() - started
    assert sorted(r.candidate_id for r in results) == ["t0", "t1", "t2"]
    for r in results:
        assert (r.status, r.attempts, r.worker) == ("timeout", 1, "batched-0")
        assert "time limit: training exceeded 5 s" in r.error
        assert artifacts.read_result(r.artifact_dir) is None
    assert 5 <= waited < 60
    wait_for(lambda: _gone(old_pid), 30, f"the ended trainer process {old_pid} to be gone")
    assert trainer.status()[0].restarts == 1

    after = _submit(trainer, swimmer_jobs("n", [7, 8]))  # the first round's program, in a fresh process
    assert after["pid"] not in (None, old_pid)
    for r in after["results"].values():
        assert r.status == "ok", r.error
        # lowered again in the new process, then loaded from the persistent cache instead of compiled
        assert (r.result.timing.compiles, r.result.timing.cache_loads) == (0, 1)


@pytest.mark.slow
def test_a_killed_trainer_process_costs_its_batch_one_attempt(trainer, first_round, swimmer_jobs):
    jobs = swimmer_jobs("k", [9, 10])
    killed: list[int] = []

    def kill_when_started():
        wait_for(lambda: (Path(jobs[0].artifact_dir) / "job.json").exists() and trainer.pid, 300,
                  "the batch to start")
        killed.append(trainer.pid)
        os.kill(killed[0], signal.SIGKILL)

    watcher = threading.Thread(target=kill_when_started, daemon=True)
    watcher.start()
    started: list = []
    results = {r.candidate_id: r for r in trainer.submit(jobs, on_start=lambda c, w: started.append(c))}
    watcher.join(5)
    assert killed, "the watcher never killed the trainer process"
    assert sorted(started) == ["k0", "k0", "k1", "k1"]  # taken twice: the killed attempt and the retry
    for r in results.values():
        assert (r.status, r.attempts) == ("ok", 2), r.error
    assert trainer.pid != killed[0]


def test_the_trainer_process_sees_only_the_allowlist(monkeypatch, tmp_path):
    monkeypatch.setenv("D2C_DATABASE_URL", "postgresql://u:pw@h/db")
    monkeypatch.setenv("MYCOMPANY_CREDS", "creds-value-1")
    monkeypatch.setenv("OPENAI_API_KEY", "sk-value-2")
    monkeypatch.setenv("JAX_API_KEY", "jax-value-3")  # an allowed prefix does not let a credential through
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    cache = tmp_path / "cache"
    with BatchedTrainer(TrainerSettings(compilation_cache_dir=str(cache))) as trainer:
        seen = trainer.describe()
        block = Path(f"/proc/{seen['pid']}/environ").read_bytes()  # read by us, not reported by the child
        pid = seen["pid"]
        assert seen["pgid"] == pid != os.getpid()  # a process group of its own
    for name in ("D2C_DATABASE_URL", "MYCOMPANY_CREDS", "OPENAI_API_KEY", "JAX_API_KEY"):
        assert name not in seen["environ"] and name not in seen["initial_environ"]
    for value in (b"pw@h", b"creds-value-1", b"sk-value-2", b"jax-value-3"):
        assert value not in block
    assert seen["compilation_cache_dir"] == str(cache) and f"D2C_JAX_CACHE_DIR={cache}".encode() in block
    assert b"XLA_FLAGS=--xla_force_host_platform_device_count=1" in block
    assert seen["cwd"] == os.getcwd()
    wait_for(lambda: _gone(pid), 30, "the closed trainer's process to end")


@pytest.mark.slow
def test_the_local_trainer_trains_with_brax_in_its_own_process(smoke_job, designs, tmp_path, cache_dir):
    good = smoke_job(TASK, 0, tmp_path / "ref", candidate_id="ref")
    bad = smoke_job(TASK, 0, tmp_path / "bad", candidate_id="bad", params=[1, 1, 1, 0.1, 0.1, -0.1])
    events: list = []
    with LocalTrainer(TrainerSettings(kind="local", compilation_cache_dir=str(cache_dir))) as trainer:
        results = {r.candidate_id: r for r in trainer.submit([bad, good], progress=events.append)}
        status = trainer.status()[0]
        pid = trainer.pid
    assert pid != os.getpid()
    assert (results["bad"].status, results["bad"].rejected_part) == ("rejected", "design")
    assert "p6" in results["bad"].error
    ref = results["ref"]
    assert (ref.status, ref.worker) == ("ok", "local-0"), ref.error
    assert ref.result.device.get("trainer") is None  # train_candidate: brax's own PPO
    assert ref.result.timing.compiles > 1  # brax jits several functions per training
    assert {e.phase for e in events if e.candidate_id == "ref"} >= {"compiling", "training", "evaluating", "done"}
    assert (status.kind, status.batches, status.batch_width) == ("local", 1, None)
    assert status.compiles >= ref.result.timing.compiles  # the whole call: checks and set-up included
