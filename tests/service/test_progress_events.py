"""Training progress reaches the run's event stream and its detail (docs/api.md, "Progress events")."""

from __future__ import annotations

from service_helpers import run_spec

from services.orchestrator.engine.spec import RunSpec
from services.orchestrator.run_adapters import RunContext, TrainingProgress
from services.trainer_worker.progress import ProgressEvent


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _event(cid: str, phase: str, steps: int = 0, **fields) -> ProgressEvent:
    return ProgressEvent(candidate_id=cid, phase=phase, steps=steps, total_steps=2048, elapsed_s=fields.pop("t", 1.0),
                         **fields)


def test_progress_events_are_stored_throttled_and_shown_in_the_run_detail(make_service, client_for):
    service, app = make_service(executor_paused=True)
    client = client_for(app)
    run = service.submit(RunSpec.model_validate(run_spec()))
    context = RunContext(run.id)
    context.round = 2
    clock, forwarded = Clock(), []
    progress = TrainingProgress(service.runs, context, forward=lambda kind, data: forwarded.append((kind, data)),
                                interval_s=2.0, clock=clock)
    progress(_event("c0", "compiling", t=0.5))
    progress(_event("c1", "compiling", t=0.5))
    clock.now += 0.5
    progress(_event("c0", "training", cache_hit=True, t=1.0))  # a phase change: stored at once
    clock.now += 0.5
    progress(_event("c0", "training", steps=1024, steps_per_second=512.0, cache_hit=True, t=3.0))  # too soon
    clock.now += 2.0
    progress(_event("c0", "training", steps=1536, steps_per_second=512.0, cache_hit=True, t=4.0))  # stored

    events = client.get(f"/api/runs/{run.id}/events").json()["events"]
    stored = [e["data"] for e in events if e["kind"] == "progress"]
    assert [(d["candidate_id"], d["phase"], d["steps"]) for d in stored] == [
        ("c0", "compiling", 0), ("c1", "compiling", 0), ("c0", "training", 0), ("c0", "training", 1536)]
    assert stored[-1] == {"round": 2, "candidate_id": "c0", "phase": "training", "elapsed_s": 4.0, "steps": 1536,
                          "total_steps": 2048, "steps_per_second": 512.0, "eta_s": 1.0, "cache_hit": True}
    assert len(forwarded) == 5 and all(kind == "candidate_progress" for kind, _ in forwarded)  # every one

    detail = client.get(f"/api/runs/{run.id}").json()
    shown = {p["candidate_id"]: (p["phase"], p["steps"], p["eta_s"]) for p in detail["training_progress"]}
    assert shown == {"c0": ("training", 1536, 1.0), "c1": ("compiling", 0, None)}
    assert detail["llm_estimate"]["requests_per_round"] == [14, 14]

    # a segmented program reports steps after each segment, without a rate: the rate (and the ETA) are derived
    progress(_event("c1", "training", steps=0, t=10.0))
    clock.now += 3.0
    progress(_event("c1", "training", steps=512, t=12.0))
    assert forwarded[-1][1]["steps_per_second"] == 256.0 and forwarded[-1][1]["eta_s"] == 6.0

    context.round = 3  # the next round's candidates replace the last round's in the detail
    progress(_event("c9", "compiling"))
    detail = client.get(f"/api/runs/{run.id}").json()
    assert [p["candidate_id"] for p in detail["training_progress"]] == ["c9"]
