"""Halving rungs and checkpoints in the batched path (job_runner): jobs with a step target train segmented
and come back `ok` with `partial`, apart from full-budget jobs; a candidate with a checkpoint is continued
segmented; the orchestrator reads a partial outcome as S at the rung. Stand-ins: nothing compiles."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from services.orchestrator.trainers import outcome_from_pool_result
from services.trainer_worker import job_runner
from services.trainer_worker.batched import runner, segmented, segments
from services.trainer_worker.batched.results import BatchTiming, PreparedJob
from services.trainer_worker.pool_result import PartialTraining
from services.trainer_worker.result import CandidateResult


@pytest.fixture
def calls(monkeypatch):
    seen = {"plain": [], "segmented": []}

    def check_batch(jobs, *, width=None, replay_limit_bytes=None):
        return [PreparedJob(job=j, task=SimpleNamespace(name=j.task), hp="smoke-hp", xml="<mujoco/>", reward=None,
                            fingerprint=j.fingerprint()) for j in jobs], {}

    def timing(chunk, width):
        return BatchTiming(started=0.0, compile_s=1.0, run_s=1.0, width=width, candidates=len(chunk), compiles=3,
                           cache_loads=0)

    def train_chunk(chunk, table, width, eval_batch=None, progress=None, started=None):
        seen["plain"].append([p.job.candidate_id for p in chunk])
        return [CandidateResult.model_construct(candidate_id=p.job.candidate_id) for p in chunk], {}, timing(chunk,
                                                                                                          width)

    def train_chunk_segmented(chunk, table, width, eval_batch=None, progress=None, started=None, *,
                              stop_at_steps=None, **kwargs):
        seen["segmented"].append(([p.job.candidate_id for p in chunk], stop_at_steps))
        if stop_at_steps is None:
            results = [CandidateResult.model_construct(candidate_id=p.job.candidate_id) for p in chunk]
        else:
            results = [PartialTraining(epoch=1, env_steps=1024, s=10.0 + i, s_3d=11.0 + i) for i in range(len(chunk))]
        return results, {}, timing(chunk, width)

    monkeypatch.setattr(runner, "check_batch", check_batch)
    monkeypatch.setattr(runner, "reward_table", lambda task, group, reward_sources=None: "table")
    monkeypatch.setattr(runner, "train_chunk", train_chunk)
    monkeypatch.setattr(segmented, "train_chunk_segmented", train_chunk_segmented)
    monkeypatch.setattr("services.trainer_worker.training.configure_compilation_cache", lambda *a, **k: None)
    monkeypatch.setattr("services.trainer_worker.brax_compat.install", lambda: None)
    return seen


def test_rung_jobs_train_segmented_apart_and_come_back_partial(calls, smoke_job, tmp_path):
    jobs = [smoke_job("swimmer", s, tmp_path / f"j{s}", candidate_id=f"j{s}", stop_at_steps=1000) for s in (0, 1)]
    jobs.append(smoke_job("swimmer", 2, tmp_path / "j2", candidate_id="j2"))
    segments.write_checkpoint(tmp_path / "j3", 1, "fp", {"x": [1.0]})  # j3 has a checkpoint to continue from
    jobs.append(smoke_job("swimmer", 3, tmp_path / "j3", candidate_id="j3"))
    emitted = []
    job_runner.run_batched(jobs, emitted.append, width=4)
    assert calls["segmented"] == [(["j0", "j1"], 1000), (["j2", "j3"], None)]  # j3's checkpoint: segmented
    assert calls["plain"] == []
    results = {m.result.candidate_id: m.result for m in emitted if m.type == "result"}
    assert results["j0"].status == "ok" and results["j0"].result is None
    assert results["j0"].partial.env_steps == 1024 and results["j1"].partial.s == 11.0
    outcome = outcome_from_pool_result(results["j1"])
    assert outcome.ok and outcome.partial and outcome.s == 11.0 and outcome.env_steps == 1024


def test_full_budget_jobs_without_checkpoints_take_the_one_shot_program(calls, smoke_job, tmp_path):
    jobs = [smoke_job("swimmer", s, tmp_path / f"f{s}", candidate_id=f"f{s}") for s in (0, 1)]
    job_runner.run_batched(jobs, lambda m: None, width=2)
    assert calls["plain"] == [["f0", "f1"]] and calls["segmented"] == []
    job_runner.run_batched([j.model_copy(update={"artifact_dir": str(tmp_path / "g")}) for j in jobs[:1]],
                           lambda m: None, width=2, segmented=True)
    assert calls["segmented"] == [(["f0"], None)]


def test_a_step_target_must_be_positive(smoke_job, tmp_path):
    with pytest.raises(ValueError, match="stop_at_steps"):
        smoke_job("swimmer", 0, tmp_path / "x", stop_at_steps=0)


def test_survivors_get_the_reward_table_their_checkpoints_were_written_with(monkeypatch, tmp_path):
    import hashlib

    seen = []
    monkeypatch.setattr(runner, "reward_table", lambda task, group, reward_sources=None: seen.append(reward_sources))

    def prepared(name, source, checkpoint=True):
        folder = tmp_path / name
        if checkpoint:
            segments.write_checkpoint(folder, 1, "fp", {"x": [1.0]})
            segments.write_reward_table(folder, ["a", "b", "c"])
        reward = SimpleNamespace(sha256=hashlib.sha256(source.encode()).hexdigest())
        return PreparedJob(job=SimpleNamespace(artifact_dir=str(folder)), task=None, hp=None, xml="", reward=reward,
                           fingerprint="fp")

    runner.table_for("task", [prepared("s0", "a"), prepared("s1", "c")])
    assert seen[-1] == ["a", "b", "c"]  # the round's table: the same program as the earlier segments
    runner.table_for("task", [prepared("s2", "a"), prepared("n0", "z", checkpoint=False)])
    assert seen[-1] is None  # a job whose reward is not in the recorded table: the group's own table
    runner.table_for("task", [prepared("n1", "a", checkpoint=False)])
    assert seen[-1] is None
