"""A real multi-process Ray cluster on this machine: `ray start --head` (no GPUs, 1 CPU) and nodes joined
with `d2c worker --num-gpus 2` (declared GPUs: this machine has none, Ray schedules by the count).

1. RayTrainerPool (trivial train function, tests/deploy/deploy_fakes.py) on a node joined by
   `d2c worker`; a second node joins; the first node's raylet is SIGKILLed mid-run: its candidates are
   re-dispatched to the second node and every candidate completes exactly once, nothing lost.
2. `d2c serve` pointed at the cluster (RAY_ADDRESS; D2C_WORKERS=2, D2C_WORKER_GPUS=true): a D2C run
   of one round of 4 candidates submitted through the REST API trains (swimmer, PPO, smoke) as one
   same-task batch of 2 on each of the two actors on the joined node, each compiling exactly once
   (the run's per-round training metrics), with no orchestrator key in any trainer's environment.

Every process of the cluster is stopped by id at the end, and no raylet of it may be left.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from deploy_cluster import REPO, LocalRayCluster, free_port, wait_for

pytestmark = [pytest.mark.slow,
              pytest.mark.filterwarnings("ignore:os.fork\\(\\) was called:RuntimeWarning")]

NODE_SECRETS = {"OPENAI_API_KEY": "sk-node-secret-a1", "D2C_LLM__API_KEY": "d2c-node-secret-a2",
                "MY_PROVIDER_TOKEN": "node-token-a3"}
ORCHESTRATOR_KEY = "sk-orchestrator-only-b1"


def jax_cache_dir() -> Path:
    return Path(os.environ["D2C_JAX_CACHE_DIR"])  # the suite's (tests/conftest.py)


@pytest.fixture(scope="module")
def cluster():
    import ray

    if ray.is_initialized():
        ray.shutdown()
    saved = os.environ.pop("RAY_ADDRESS", None)
    local = LocalRayCluster()
    try:
        with local.driver_environment():
            local.start_head(num_cpus=1, num_gpus=0)
            ray.init(address=local.address, logging_level="ERROR", log_to_driver=False)
            try:
                yield local
            finally:
                ray.shutdown()
    finally:
        local.stop()
        if saved is not None:
            os.environ["RAY_ADDRESS"] = saved
    assert local.leftover_pids() == [], "processes of the test cluster survived its teardown"
    assert local.raylet_pids() == []


def alive_nodes() -> dict[str, dict]:
    """{the d2c-test-node label ("head" for the head): node info} of the live nodes."""
    import ray

    return {n["Labels"].get("d2c-test-node", "head"): n for n in ray.nodes() if n["Alive"]}


def wait_for_nodes(*names: str, gpus: float, timeout: float = 90) -> dict[str, dict]:
    import ray

    def ready():
        nodes = alive_nodes()
        return nodes if set(names) <= set(nodes) and ray.cluster_resources().get("GPU", 0) == gpus else None

    return wait_for(ready, timeout, f"nodes {names} with {gpus:g} GPUs in all")


def session_of(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[3])


def smoke_jobs(tmp_path: Path, count: int):
    from services.trainer_worker.hyperparams import Budget
    from services.trainer_worker.job import TrainingJob
    from shared.tasks import get_task

    default = list(get_task("swimmer").design_space.default)
    return [TrainingJob(candidate_id=f"c{i}", task="swimmer", params=default, budget=Budget(profile="smoke"), seed=i,
                        artifact_dir=str(tmp_path / f"c{i}")) for i in range(count)]


def test_pool_reschedules_a_lost_node_s_candidates_and_loses_none(cluster, tmp_path):
    from deploy_fakes import MarkerTrainerPool, done_marker, started_markers

    node_a = cluster.add_worker("a", num_gpus=2, num_cpus=2, extra_env=NODE_SECRETS)
    nodes = wait_for_nodes("a", gpus=2)
    assert nodes["a"]["Resources"]["GPU"] == 2 and nodes["a"]["Resources"]["CPU"] == 2
    assert nodes["a"]["Labels"]["d2c-role"] == "trainer" and nodes["a"]["Labels"]["d2c-version"] == "0.1.0"
    assert "GPU" not in nodes["head"]["Resources"]

    pool = MarkerTrainerPool(use_gpus=True, max_attempts=3)
    try:
        # One actor per GPU of the cluster, all on node a, one GPU each.
        assert pool.num_actors == 2 and pool.use_gpus
        where = pool.where()
        assert {w["node_id"] for w in where} == {nodes["a"]["NodeID"]}
        assert sorted(g for w in where for g in w["gpu_ids"]) == ["0", "1"]
        assert {session_of(w["pid"]) for w in where} == {node_a.pgid}  # processes of the `d2c worker` node
        for seen in pool.describe():  # the node was started without the keys its launcher's shell held
            assert seen["secret_names"] == [] and not any(seen["initial_environ_secrets"].values())
            assert "D2C_LLM__API_KEY" not in seen["initial_environ_secrets"]
            assert "MY_PROVIDER_TOKEN" not in seen["initial_environ_secrets"]
            assert seen["xla_preallocate"] == "false"

        cluster.add_worker("b", num_gpus=2, num_cpus=2)
        nodes = wait_for_nodes("a", "b", gpus=4)
        jobs = smoke_jobs(tmp_path, 4)
        killed: dict[str, float] = {}

        def remove_node_a():  # once c0 and c1 are training on node a
            wait_for(lambda: all(started_markers(j.artifact_dir) for j in jobs[:2]), 120, "c0 and c1 to start")
            killed["raylet"] = cluster.kill_raylet("a")
            killed["at"] = time.monotonic()

        killer = threading.Thread(target=remove_node_a, daemon=True)
        killer.start()
        results = {r.candidate_id: r for r in pool.submit(jobs)}
        killer.join(timeout=60)

        assert "raylet" in killed and node_a.proc.returncode is not None  # node a is gone
        assert set(results) == {"c0", "c1", "c2", "c3"}
        assert {r.status for r in results.values()} == {"ok"}, {r.candidate_id: r.error for r in results.values()}
        assert {c: r.attempts for c, r in results.items()} == {"c0": 2, "c1": 2, "c2": 1, "c3": 1}
        assert pool.replaced_actors == 2
        for job in jobs:  # every candidate finished once, on the surviving node
            assert done_marker(job.artifact_dir)["node_id"] == nodes["b"]["NodeID"]
        starts = {j.candidate_id: sorted(m["node_id"] for m in started_markers(j.artifact_dir)) for j in jobs}
        assert starts["c0"] == starts["c1"] == sorted([nodes["a"]["NodeID"], nodes["b"]["NodeID"]])
        assert starts["c2"] == starts["c3"] == [nodes["b"]["NodeID"]]
        assert {w["node_id"] for w in pool.where()} == {nodes["b"]["NodeID"]}
        wait_for(lambda: "a" not in alive_nodes(), 30, "node a to be marked dead")
        assert killed["raylet"] not in cluster.raylet_pids()
    finally:
        pool.close()
        cluster.remove_worker("b")
        cluster.workers.pop("a", None)
    wait_for_nodes(gpus=0, timeout=60)


def test_a_run_submitted_over_rest_trains_on_the_cluster(cluster, tmp_path):
    node = cluster.add_worker("svc", num_gpus=2, num_cpus=2)
    wait_for_nodes("svc", gpus=2)
    # The orchestrator image's entrypoint waits like this before `d2c serve` builds its pool.
    wait = subprocess.run([sys.executable, str(REPO / "docker" / "wait_for_ray.py"), "--address", cluster.address,
                           "--gpus", "2", "--timeout", "60"], capture_output=True, text=True, timeout=120)
    assert wait.returncode == 0 and f"2 GPUs at {cluster.address}" in wait.stderr, wait.stderr

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = {**os.environ, "RAY_ADDRESS": cluster.address, "D2C_WORKERS": "2", "D2C_WORKER_GPUS": "true",
           "D2C_JAX_CACHE_DIR": str(jax_cache_dir()), "D2C_OPENAI_API_KEY": ORCHESTRATOR_KEY}
    env.pop("D2C_TRAINER_FACTORY", None)
    log = tmp_path / "serve.log"
    serve = subprocess.Popen([sys.executable, "-m", "cli.main", "serve", "--db", f"sqlite:///{tmp_path / 'd2c.sqlite'}",
                              "--data-dir", str(tmp_path / "data"), "--port", str(port)],
                             cwd=REPO, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT)
    try:
        def healthy():
            assert serve.poll() is None, f"d2c serve exited: {log.read_text()[-3000:]}"
            try:
                return httpx.get(f"{url}/healthz", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(healthy, 180, "d2c serve to answer /healthz", interval=0.5)
        workers = httpx.get(f"{url}/api/workers", timeout=10).json()
        assert workers["mode"] == "ray" and [w["kind"] for w in workers["workers"]] == ["ray_gpu", "ray_gpu"]

        # One round of 2 designs x 2 rewards: two actors, one same-task batch of 2 each.
        spec = {"task": "swimmer", "method": "d2c", "budget": "smoke", "llm": "offline", "seed": 0,
                "rounds": 1, "designs": 2, "rewards": 2, "robustness": "off"}
        created = httpx.post(f"{url}/api/runs", json=spec, timeout=30)
        assert created.status_code == 201, created.text
        run_id = created.json()["id"]

        def finished():
            body = httpx.get(f"{url}/api/runs/{run_id}", timeout=10).json()
            return body if body["state"] in ("succeeded", "failed", "cancelled") else None

        run = wait_for(finished, 1500, f"run {run_id} to finish", interval=2)
        assert run["state"] == "succeeded", run.get("error")
        assert run["progress"]["candidates_done"] == 4 and run["progress"]["candidates_failed"] == 0
        candidates = httpx.get(f"{url}/api/runs/{run_id}/archive", timeout=10).json()["candidates"]
        for candidate in candidates:
            assert candidate["state"] == "succeeded" and candidate["attempts"] == 1 and candidate["s"] > 0
            assert candidate["metrics"]["train_env_steps"] == 2048.0  # the smoke PPO budget, trained in full
            assert candidate["metrics"]["train_batch_width"] == 2.0
        best = candidates[0]
        files = {a["name"] for a in httpx.get(f"{url}/api/candidates/{best['id']}/artifacts", timeout=10).json()}
        assert {"result.json", "policy.msgpack", "curve.json", "rollout.npz"} <= files

        # The run's metrics: the round went to both actors as one batch each, and each compiled exactly once.
        (training,) = [r["training"] for r in run["best_per_round"]]
        assert training["candidates"] == 4 and training["compiles"] == 2 and training["training_s"] > 0
        assert [(w["worker"], w["candidates"], w["program_calls"], w["batch_widths"], w["compiles"])
                for w in training["workers"]] == [("ray-0", 2, 1, [2], 1), ("ray-1", 2, 1, [2], 1)]

        # The actors: one GPU each, on the joined node; the orchestrator's key never reached a trainer process.
        workers = httpx.get(f"{url}/api/workers", timeout=10).json()["workers"]
        assert [(w["id"], w["batches"], w["compiles"], w["batch_width"]) for w in workers] == [
            ("ray-0", 1, 1, 2), ("ray-1", 1, 1, 2)]
        assert sorted(tuple(w["details"]["gpu_ids"]) for w in workers) == [("0",), ("1",)]
        for w in workers:
            pid = w["details"]["pid"]
            assert session_of(pid) == node.pgid  # trainers run on the joined node
            assert ORCHESTRATOR_KEY.encode() not in Path(f"/proc/{pid}/environ").read_bytes()
    finally:
        serve.terminate()
        try:
            serve.wait(timeout=60)
        except subprocess.TimeoutExpired:
            serve.kill()
            serve.wait(timeout=30)
        cluster.remove_worker("svc")
