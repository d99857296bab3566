"""Segmented training (batched/segmented.py) at the tiny budgets: epoch by epoch from Python, with the whole
state checkpointed after each, it equals the one-shot program bit for bit (PPO and SAC); a crash between
segments resumes from the last checkpoint with the uninterrupted result; a step target (a halving rung)
stops early, keeps the checkpoint, and the continued job equals a straight run.

The one-shot reference is the same executables with every epoch in one segment call (the epoch count is
a runtime input of the segment program); each program set is compiled once per session."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from services.trainer_worker import artifacts
from services.trainer_worker.batched import segments
from services.trainer_worker.batched.runner import check_batch, reward_table, run_batch
from services.trainer_worker.batched.segmented import SEGMENT_PROGRAM_NAMES, train_chunk_segmented
from services.trainer_worker.pool_result import PartialTraining
from shared.tasks import get_task

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]  # three compilations: minutes on a loaded CPU

TINY = {"episode_length": 32, "eval_episodes": 16}
SAC_TINY = {"episode_length": 32, "eval_episodes": 16, "max_replay_size": 512}


def _jobs(job_factory, task, root, seeds=(0, 1), rewards=("stock", "paper"), overrides=TINY):
    t = get_task(task)
    designs = [list(t.design_space.default), list(t.published_best)]
    return job_factory(task, root, designs, list(seeds), list(rewards), overrides=overrides)


def _in_one_call(jobs):
    """The jobs trained by the same executables with every epoch in one segment call (the one-shot run)."""
    prepared, rejected = check_batch(jobs)
    assert not rejected
    table = reward_table(get_task(jobs[0].task), prepared)
    results, diverged, timing = train_chunk_segmented(prepared, table, len(jobs), 1, epochs_per_call=10**6)
    assert not diverged
    return results, timing


@pytest.fixture(scope="session")
def ppo_pair(tmp_path_factory, job_factory, jax_cache_dir):
    """Two ant candidates trained epoch by epoch (a checkpoint each) and in one call, and the progress events."""
    root = tmp_path_factory.mktemp("seg-ppo")
    events = []
    seg = run_batch(_jobs(job_factory, "ant", root / "seg"), eval_batch=1, segmented=True,
                    compilation_cache_dir=jax_cache_dir, progress=events.append)
    one, one_timing = _in_one_call(_jobs(job_factory, "ant", root / "one"))
    return {"root": root, "one": one, "one_timing": one_timing, "seg": seg, "events": events}


def _same(a, b, dir_a, dir_b):
    assert a.s == b.s and a.s_3d == b.s_3d
    assert a.evaluation == b.evaluation and a.steps == b.steps
    assert (Path(dir_a) / artifacts.POLICY).read_bytes() == (Path(dir_b) / artifacts.POLICY).read_bytes()
    curve_a = json.loads((Path(dir_a) / artifacts.CURVE).read_text())
    curve_b = json.loads((Path(dir_b) / artifacts.CURVE).read_text())
    assert [(c["steps"], c["eval_reward"], c["s"]) for c in curve_a] == [(c["steps"], c["eval_reward"], c["s"])
                                                                         for c in curve_b]


def test_ppo_segment_wise_equals_one_shot_bit_for_bit(ppo_pair):
    for a, b in zip(ppo_pair["one"], ppo_pair["seg"].results, strict=True):
        _same(a, b, ppo_pair["root"] / "one" / a.candidate_id,
              ppo_pair["root"] / "seg" / b.candidate_id)
        assert b.steps.actual == 2048
    # One compiled set (start, segment, evaluate) for the whole call; no checkpoint left once result.json is there.
    call = ppo_pair["seg"].calls[0]
    assert call.compiles + call.cache_loads == 3 and len(call.fingerprint) == 64
    assert ppo_pair["one_timing"].compile_s == 0.0 and ppo_pair["one_timing"].fingerprint == call.fingerprint
    assert all(segments.saved_segments(ppo_pair["root"] / "seg" / r.candidate_id) == [] for r in ppo_pair["seg"].results)


def test_each_segment_reports_its_curve_point(ppo_pair):
    points = [(e.candidate_id, e.steps, e.s, e.eval_reward) for e in ppo_pair["events"]
              if e.phase == "training" and e.s is not None]
    curve = json.loads((ppo_pair["root"] / "seg" / "c0" / artifacts.CURVE).read_text())
    assert [(s, sc, r) for cid, s, sc, r in points if cid == "c0"] == [
        (c["steps"], c["s"], c["eval_reward"]) for c in curve[1:]]
    assert [s for cid, s, *_ in points if cid == "c1"] == [1024, 2048]


def test_a_crash_between_segments_resumes_from_the_last_checkpoint(ppo_pair, job_factory, tmp_path, jax_cache_dir):
    jobs = _jobs(job_factory, "ant", tmp_path)
    prepared, rejected = check_batch(jobs)
    assert not rejected
    table = reward_table(get_task("ant"), prepared)

    class Crash(Exception):
        pass

    def crash(epoch):
        raise Crash(epoch)

    with pytest.raises(Crash):
        train_chunk_segmented(prepared, table, 2, 1, after_segment=crash)
    for job in jobs:
        assert segments.saved_segments(job.artifact_dir) == [1]
        assert not (Path(job.artifact_dir) / artifacts.RESULT).exists()
    events = []
    resumed = run_batch(jobs, eval_batch=1, progress=events.append)  # the checkpoints make it segmented
    # It started from segment 1 (no step-0 training event), and equals the uninterrupted run.
    assert [e.steps for e in events if e.phase == "training" and e.candidate_id == "c0"] == [1024, 2048]
    for a, b in zip(ppo_pair["seg"].results, resumed.results, strict=True):
        _same(a, b, ppo_pair["root"] / "seg" / a.candidate_id, tmp_path / b.candidate_id)


def test_a_step_target_stops_early_and_the_continued_job_equals_a_straight_run(ppo_pair, job_factory, tmp_path):
    jobs = [j.model_copy(update={"stop_at_steps": 1000}) for j in _jobs(job_factory, "ant", tmp_path)]
    rung = run_batch(jobs, eval_batch=1)
    for r in rung.results:
        assert isinstance(r, PartialTraining) and (r.epoch, r.env_steps) == (1, 1024)
        assert [p["steps"] for p in r.curve] == [0, 1024]
    for job in jobs:
        assert segments.saved_segments(job.artifact_dir) == [1]
        assert not (Path(job.artifact_dir) / artifacts.RESULT).exists()
    # S at the rung is the protocol's S from the rung's parameters: the straight run's curve point is its
    # stochastic curve run (other key), so compare the rung curve point instead.
    straight = json.loads((ppo_pair["root"] / "seg" / "c0" / artifacts.CURVE).read_text())
    assert rung.results[0].curve[1]["s"] == straight[1]["s"]
    full = run_batch([j.model_copy(update={"stop_at_steps": None}) for j in jobs], eval_batch=1)
    for a, b in zip(ppo_pair["seg"].results, full.results, strict=True):
        _same(a, b, ppo_pair["root"] / "seg" / a.candidate_id, tmp_path / b.candidate_id)


def test_sac_segment_wise_equals_one_shot_bit_for_bit(tmp_path, job_factory, jax_cache_dir):
    seg = run_batch(_jobs(job_factory, "hopper", tmp_path / "seg", overrides=SAC_TINY), eval_batch=1,
                    segmented=True, compilation_cache_dir=jax_cache_dir)
    one, _ = _in_one_call(_jobs(job_factory, "hopper", tmp_path / "one", overrides=SAC_TINY))
    for a, b in zip(one, seg.results, strict=True):
        _same(a, b, tmp_path / "one" / a.candidate_id, tmp_path / "seg" / b.candidate_id)
        assert b.steps.actual == b.steps.expected == 1024
    assert seg.calls[0].compiles + seg.calls[0].cache_loads == 3
    assert SEGMENT_PROGRAM_NAMES["sac"][1] == "batched_sac_segment"
