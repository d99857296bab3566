"""Segmented training in a trainer process (TrainerSettings.segmented): a SIGKILL of the trainer process
mid-candidate costs the batch one attempt, and the retry continues each candidate from its last
checkpoint (never from zero) to the uninterrupted run's result, bit for bit; curve points stream as
progress events. Swimmer at the smoke budget: two epochs, a checkpoint after each."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

import pytest
from waiting import wait_for

from services.trainer_worker import artifacts
from services.trainer_worker.batched import segments
from services.trainer_worker.trainers import BatchedTrainer, TrainerSettings

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]  # three compilations: minutes on a loaded CPU
TASK = "swimmer"




@pytest.fixture(scope="module")
def trainer(tmp_path_factory):
    cache = tmp_path_factory.mktemp("jax-cache-segmented")
    with BatchedTrainer(TrainerSettings(compilation_cache_dir=str(cache), segmented=True)) as trainer:
        yield trainer


def _jobs(smoke_job, root: Path, prefix: str):
    from shared.tasks import get_task

    stock = list(get_task(TASK).design_space.default)
    designs = [stock, [0.9, 1.0, 1.1, 0.1, 0.1, 0.1]]  # near the stock body (the published best diverges)
    return [smoke_job(TASK, seed, root / f"{prefix}{seed}", candidate_id=f"{prefix}{seed}", params=designs[seed])
            for seed in (0, 1)]


def _curve_points(events, candidate_id):
    return [(e.steps, e.eval_reward, e.s) for e in events if e.candidate_id == candidate_id and e.s is not None]


def test_a_killed_trainer_process_resumes_from_the_last_segment(trainer, smoke_job, tmp_path):
    events_u: list = []
    straight = {r.candidate_id: r for r in trainer.submit(_jobs(smoke_job, tmp_path, "u"), progress=events_u.append)}
    assert all(r.status == "ok" for r in straight.values()), [r.error for r in straight.values()]
    total = straight["u0"].result.steps.actual
    assert [p[0] for p in _curve_points(events_u, "u0")] == [total // 2, total]  # a point per segment, live

    jobs = _jobs(smoke_job, tmp_path, "k")
    killed: list[int] = []

    def kill_after_the_first_segment():
        wait_for(lambda: all(segments.saved_segments(j.artifact_dir) for j in jobs) and trainer.pid, 900,
                  "the first segment's checkpoints")
        killed.append(trainer.pid)
        os.kill(killed[0], signal.SIGKILL)

    watcher = threading.Thread(target=kill_after_the_first_segment, daemon=True)
    watcher.start()
    events_k: list = []
    resumed = {r.candidate_id: r for r in trainer.submit(jobs, progress=events_k.append)}
    watcher.join(5)
    assert killed, "the watcher never killed the trainer process"
    assert trainer.pid != killed[0]
    for seed in (0, 1):
        a, b = straight[f"u{seed}"], resumed[f"k{seed}"]
        assert (b.status, b.attempts) == ("ok", 2), b.error
        assert a.result.s == b.result.s and a.result.evaluation == b.result.evaluation
        assert a.result.steps == b.result.steps
        assert (Path(a.artifact_dir) / artifacts.POLICY).read_bytes() == (Path(b.artifact_dir) / artifacts.POLICY
                                                                          ).read_bytes()
        assert [(c.steps, c.eval_reward, c.s) for c in artifacts.read_curve(b.artifact_dir)] == [
            (c.steps, c.eval_reward, c.s) for c in artifacts.read_curve(a.artifact_dir)]
        # The first segment's point was reported once: the retry continued after it, never from zero.
        points = _curve_points(events_k, f"k{seed}")
        assert points.count(_curve_points(events_u, f"u{seed}")[0]) == 1
        assert sorted(set(points)) == sorted(_curve_points(events_u, f"u{seed}"))
        assert segments.saved_segments(b.artifact_dir) == []  # result.json written: checkpoints gone
