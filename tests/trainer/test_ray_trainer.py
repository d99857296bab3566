"""RayTrainer on a real private Ray runtime with 2 CPU actors: batches per actor, compile counts, re-dispatch
of a lost actor's unfinished candidates, and the allowlisted environment of the runtime and its actors.

Credentials are exported in this process before the runtime starts, as an orchestrator holding
D2C_DATABASE_URL (with its password) or a key under an unforeseen name would have them. The module's
persistent compilation cache starts empty, so the compile counts are exact: round 1 (4 swimmer
candidates, smoke budget, stock reward) is 2 batches of 2, and each actor compiles the width-2
program once; every later round compiles nothing.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import ray.cloudpickle
from waiting import wait_for

from services.trainer_worker import artifacts
from services.trainer_worker.pool import RayTrainerPool, TrainerActor, start_local_ray, stop_local_ray
from services.trainer_worker.ray_trainer import RayTrainer
from services.trainer_worker.trainers import TrainerSettings

# Ray starts its processes with fork+exec while JAX threads run in this process; exec follows at once.
# Two actors compile at once on a 2-core machine: the first round may take longer than the suite's 900 s.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400),
              pytest.mark.filterwarnings("ignore:os.fork\\(\\) was called:RuntimeWarning")]
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the fake actor below, for Ray's workers

TASK = "swimmer"
SECRETS = {"D2C_DATABASE_URL": "postgresql://u:pw@h/db", "MYCOMPANY_CREDS": "mycompany-creds-1",
           "OPENAI_API_KEY": "sk-parent-secret-2"}




@pytest.fixture(scope="module")
def ray_runtime():
    import ray

    if ray.is_initialized():
        ray.shutdown()
    saved = {k: os.environ.get(k) for k in SECRETS}
    os.environ.update(SECRETS)
    runtime = start_local_ray(num_cpus=2, num_gpus=0)
    try:
        yield runtime
    finally:
        stop_local_ray()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    assert runtime.leftover_pids() == [], "processes of the private runtime survived stop_local_ray()"
    assert not runtime.temp_dir.exists()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("jax-cache-ray")


@pytest.fixture(scope="module")
def trainer(ray_runtime, cache_dir):
    with RayTrainer(TrainerSettings(kind="ray", workers=2, use_gpus=False,
                                    compilation_cache_dir=str(cache_dir))) as trainer:
        yield trainer


@pytest.fixture(scope="module")
def swimmer_jobs(smoke_job, tmp_path_factory):
    """`swimmer_jobs(prefix, seeds, scale)`: stock-reward swimmer jobs near the stock body (lengths x scale)."""
    root = tmp_path_factory.mktemp("ray-trainer")

    def make(prefix: str, seeds, scale: float = 1.0):
        designs = [[1.0 * scale, 1.0, 1.0, 0.1, 0.1, 0.1], [0.9, 1.0 * scale, 1.1, 0.1, 0.1, 0.1],
                   [1.1, 0.9, 1.0 * scale, 0.09, 0.1, 0.11], [1.0, 1.05 * scale, 0.95, 0.1, 0.09, 0.1]]
        return [smoke_job(TASK, seed, root / f"{prefix}{i}", candidate_id=f"{prefix}{i}", params=designs[i])
                for i, seed in enumerate(seeds)]

    return make


def _round(trainer, jobs, on_start=None):
    started, events = [], []

    def record(cid, worker):
        started.append((cid, worker))
        if on_start is not None:
            on_start(cid, worker)

    results = {r.candidate_id: r for r in trainer.submit(jobs, on_start=record, progress=events.append)}
    return {"results": results, "started": started, "events": events,
            "status": {s.id: s for s in trainer.status()}}


@pytest.fixture(scope="module")
def round1(trainer, swimmer_jobs):
    return _round(trainer, swimmer_jobs("r1-", [0, 1, 2, 3]))


@pytest.fixture(scope="module")
def round2(trainer, round1, swimmer_jobs):
    return _round(trainer, swimmer_jobs("r2-", [4, 5, 6, 7], scale=0.95))


def test_the_runtime_and_its_actors_see_only_the_allowlist(ray_runtime, trainer, cache_dir):
    import ray

    assert os.environ["D2C_DATABASE_URL"] == SECRETS["D2C_DATABASE_URL"]  # this process still holds them

    @ray.remote(num_cpus=0)
    def plain_task():  # any worker of the runtime, not just ours: the raylet itself started without them
        block = Path(f"/proc/{os.getpid()}/environ").read_bytes()
        return {k: os.environ.get(k) for k in SECRETS}, block

    seen, block = ray.get(plain_task.remote())
    assert seen == {"D2C_DATABASE_URL": None, "MYCOMPANY_CREDS": None, "OPENAI_API_KEY": ""}  # "": blanked
    assert all(value.encode() not in block for value in SECRETS.values())

    described = trainer.describe()
    assert len(described) == 2 and len({d["pid"] for d in described}) == 2
    for d in described:
        block = Path(f"/proc/{d['pid']}/environ").read_bytes()  # read by this process, not reported by the actor
        for name, value in SECRETS.items():
            assert name not in d["environ"]
            assert value.encode() not in block
        assert "D2C_DATABASE_URL" not in d["initial_environ"] and "MYCOMPANY_CREDS" not in d["initial_environ"]
        assert d["compilation_cache_dir"] == str(cache_dir)
        assert f"D2C_JAX_CACHE_DIR={cache_dir}".encode() in block
        assert d["jax_platforms"] == "cpu"
        assert {"D2C_DATABASE_URL", "MYCOMPANY_CREDS"}.isdisjoint(d["removed_secrets"])  # never there to remove


def test_a_round_is_one_batch_per_actor_and_each_actor_compiles_once(round1):
    results = round1["results"]
    assert set(results) == {"r1-0", "r1-1", "r1-2", "r1-3"}
    for r in results.values():
        assert (r.status, r.attempts) == ("ok", 1), r.error
        timing = r.result.timing
        assert (timing.batch_width, timing.batch_candidates, timing.compiles, timing.cache_loads) == (2, 2, 1, 0)
    by_worker = Counter(r.worker for r in results.values())
    assert by_worker == {"ray-0": 2, "ray-1": 2}
    assert sorted(round1["started"]) == sorted((cid, r.worker) for cid, r in results.items())
    phases = {cid: [e.phase for e in round1["events"] if e.candidate_id == cid] for cid in results}
    assert phases == {cid: ["compiling", "training", "writing", "done"] for cid in results}  # streamed from actors
    for worker in ("ray-0", "ray-1"):
        s = round1["status"][worker]
        assert (s.kind, s.busy, s.compiles, s.cache_loads, s.batches, s.batch_width) == ("ray_cpu", False, 1, 0, 1, 2)
        assert s.last_batch_train_time_s > 0 and s.pid is not None


def test_the_next_round_compiles_nothing_on_either_actor(round1, round2):
    for r in round2["results"].values():
        assert (r.status, r.attempts) == ("ok", 1), r.error
        assert (r.result.timing.compiles, r.result.timing.cache_loads, r.result.timing.batch_width) == (0, 0, 2)
    assert Counter(r.worker for r in round2["results"].values()) == {"ray-0": 2, "ray-1": 2}
    for worker in ("ray-0", "ray-1"):
        s = round2["status"][worker]
        assert (s.compiles, s.batches) == (1, 2)
        assert s.pid == round1["status"][worker].pid  # the same actors kept their executables


def test_a_killed_actor_s_unfinished_candidates_are_dispatched_again(trainer, round2, swimmer_jobs):
    jobs = swimmer_jobs("r3-", [8, 9, 10, 11], scale=1.05)
    pids = {s.id: s.pid for s in trainer.status()}
    killed: list = []

    def on_start(cid, worker):
        if cid == "r3-0" and not killed:
            killed.append(None)  # once: the retry of r3-0 must run undisturbed

            def kill_when_started():
                folder = Path(jobs[0].artifact_dir)
                wait_for(lambda: (folder / "job.json").exists(), 300, "the victim's batch to start")
                os.kill(pids[worker], signal.SIGKILL)
                killed[0] = (worker, pids[worker], (folder / "result.json").exists(),
                             (Path(jobs[1].artifact_dir) / "result.json").exists())

            threading.Thread(target=kill_when_started, daemon=True).start()

    third = _round(trainer, jobs, on_start=on_start)
    results = third["results"]
    assert killed and killed[0] is not None, "the watcher never killed the actor"
    victim_worker, _, victim_done, mate_done = killed[0]
    assert not victim_done and not mate_done  # killed mid-batch: neither candidate of the batch had finished
    assert set(results) == {"r3-0", "r3-1", "r3-2", "r3-3"}  # none lost
    taken = Counter(cid for cid, _ in third["started"])
    victims = {cid for cid, n in taken.items() if n == 2}
    assert victims == {"r3-0", "r3-1"}  # the killed batch, both unfinished: dispatched again, as one batch
    first_worker = {cid: worker for cid, worker in reversed(third["started"])}
    assert {first_worker[cid] for cid in victims} == {victim_worker}
    assert results["r3-0"].worker == results["r3-1"].worker  # the retry is one batch on one actor
    for cid, r in results.items():
        assert r.status == "ok", r.error
        assert r.attempts == (2 if cid in victims else 1)
        assert taken[cid] == r.attempts  # never trained more often than its attempts say
        assert r.result.timing.compiles == 0  # the survivor's executable, or the persistent cache's
    statuses = {s.id: s for s in trainer.status()}
    assert statuses[victim_worker].restarts == 1 and statuses[victim_worker].pid != pids[victim_worker]


# ---- a finished candidate of a lost batch is never trained again ------------------------------------------------
class HalfBatchActor(TrainerActor):
    """Trains a batch by copying a real result: writes the first candidate's result.json, then (if the block
    file exists: the first attempt) blocks without reporting it, standing for an actor lost after writing."""

    def train_batch(self, request_json: str):
        from services.trainer_worker.pool_result import PoolResult
        from services.trainer_worker.result import CandidateResult
        from services.trainer_worker.trainer_messages import BatchStarted, ResultMessage, TrainRequest

        request = TrainRequest.model_validate_json(request_json)
        yield BatchStarted(candidate_ids=[j.candidate_id for j in request.jobs], width=request.width).model_dump_json()
        for i, job in enumerate(request.jobs):
            folder = Path(job.artifact_dir)
            template = CandidateResult.model_validate_json((folder.parent / "template.json").read_text())
            result = template.model_copy(update={"candidate_id": job.candidate_id, "fingerprint": job.fingerprint()})
            artifacts.atomic_write_text(folder / "result.json", result.model_dump_json())
            (folder / f"trained-{os.getpid()}").touch()
            block = folder.parent / "block"
            if i == 0 and block.exists():
                block.unlink()
                while True:  # until the test kills this actor
                    time.sleep(0.5)
            yield ResultMessage(result=PoolResult(candidate_id=job.candidate_id, status="ok", attempts=1,
                                                  artifact_dir=job.artifact_dir, result=result)).model_dump_json()


class HalfBatchPool(RayTrainerPool):
    def _start_slot(self, index: int, generation: int = 0):
        import ray

        self._actor_class = ray.remote(HalfBatchActor)
        return super()._start_slot(index, generation)


def test_a_finished_candidate_of_a_lost_batch_is_not_trained_again(ray_runtime, round1, smoke_job, tmp_path):
    (tmp_path / "template.json").write_text(round1["results"]["r1-0"].result.model_dump_json())
    (tmp_path / "block").touch()
    jobs = [smoke_job(TASK, s, tmp_path / f"h{s}", candidate_id=f"h{s}") for s in (0, 1)]
    dispatched: list = []
    # No CPU of its own: the RayTrainer's two actors hold the runtime's two CPUs.
    with HalfBatchPool(num_actors=1, use_gpus=False, cpus_per_actor=0, max_attempts=3,
                       on_dispatch=lambda info: dispatched.append((info.candidate_id, info.attempt))) as pool:
        (described,) = pool.describe()

        def kill_after_the_first_result():
            wait_for(lambda: (tmp_path / "h0" / "result.json").exists() and not (tmp_path / "block").exists(), 120,
                      "the first candidate's result.json")
            os.kill(described["pid"], signal.SIGKILL)

        threading.Thread(target=kill_after_the_first_result, daemon=True).start()
        results = {r.candidate_id: r for r in pool.submit_batches([(jobs, 2)])}
        assert pool.replaced_actors == 1
    assert dispatched == [("h0", 1), ("h1", 1), ("h1", 2)]  # only the unfinished one again
    assert (results["h0"].status, results["h0"].attempts) == ("ok", 1)  # found complete on disk
    assert (results["h1"].status, results["h1"].attempts) == ("ok", 2)
    assert results["h0"].result.fingerprint == jobs[0].fingerprint()
    assert len(list((tmp_path / "h0").glob("trained-*"))) == 1  # trained by the lost actor only
    assert len(list((tmp_path / "h1").glob("trained-*"))) == 1  # by the replacement only
