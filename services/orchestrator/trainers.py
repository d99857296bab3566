"""The trainer a process's runs share, behind the engine's TrainerPort.

The trainers themselves are services/trainer_worker's (`build_trainer(TrainerSettings)`, docs/training.md):

- `batched` (the default everywhere): a round's same-task candidates train together in one compiled
  program, in a long-lived trainer process;
- `local`: one brax training per candidate (`train_candidate`), the reference path, in a trainer process;
- `ray`: Ray actors (one per GPU, else per CPU), each training a same-task batch with the batched program.

Every kind holds each candidate to a wall-clock limit (`D2C_TRAINING_TIME_LIMIT_S`), never trains in this
process (LLM-written reward code never runs beside the API or the keys), and gives its trainers an
allowlisted environment. `WorkerTrainer` turns their per-job results into the engine's outcomes and
knows which run each worker trains for `GET /api/workers`; `InProcessTrainer` carries an injected
TrainerPort (tests, `D2C_TRAINER_FACTORY`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime

from services.orchestrator.engine.ports import TrainerPort, TrainingOutcome
from services.orchestrator.settings import OrchestratorSettings
from services.orchestrator.storage.tables import utcnow
from services.trainer_worker.job import TrainingJob
from services.trainer_worker.progress import ProgressEvent, ProgressFn
from services.trainer_worker.result import CandidateResult

OnStart = Callable[[str, str], None]  # (candidate id, worker id), called when a trainer takes the job
OnCurve = Callable[[str, dict], None]  # (candidate id, {steps, total_steps, eval_reward, s}) after each segment


def progress_data(event: ProgressEvent, round_index: int | None) -> dict:
    """A trainer's progress event as the run's event stream keeps it (docs/api.md, "Progress events")."""
    eta = event.eta_s
    return {"round": round_index, "candidate_id": event.candidate_id, "phase": event.phase,
            "elapsed_s": round(event.elapsed_s, 2), "steps": event.steps, "total_steps": event.total_steps,
            "steps_per_second": None if event.steps_per_second is None else round(event.steps_per_second, 1),
            "eta_s": None if eta is None else round(eta, 1), "cache_hit": event.cache_hit}

# Evaluation summary fields the judges and the analysis read (docs/evaluation.md).
_JUDGE_FIELDS = ("forward_velocity", "control_energy", "energy_per_metre", "episode_length", "fall_rate",
                 "uprightness", "displacement", "forward_displacement", "episode_return", "max_steps")


def outcome_from_result(result: CandidateResult, artifact_dir: str, attempts: int = 1,
                        worker: str | None = None) -> TrainingOutcome:
    """A trained candidate's result as the engine records it: S, S_3d and the metrics the judges read."""
    stochastic = result.evaluation["stochastic"]
    metrics: dict[str, float] = {"score": result.s, "score_3d": result.s_3d, "score_std": result.s_std}
    for name in _JUDGE_FIELDS:
        value = getattr(stochastic, name)
        if value is not None:
            metrics[name] = float(value)
    metrics.update({f"reward_{k}": float(v) for k, v in stochastic.reward_components.items()})
    deterministic = result.evaluation.get("deterministic")
    if deterministic is not None:
        metrics["score_deterministic"] = deterministic.s
    metrics.update(robustness_metrics(result))
    timing = result.timing
    untrained = untrained_score(artifact_dir)
    if untrained is not None:
        metrics["score_untrained"] = untrained
    metrics["train_env_steps"] = float(result.steps.actual)
    metrics["train_steps_per_second"] = float(timing.steps_per_second)
    metrics["train_wall_time_s"] = float(timing.wall_time_s)
    for name in ("compile_s", "batch_width", "batch_candidates", "batch_wall_time_s", "compiles", "cache_loads"):
        value = getattr(timing, name, None)
        if value is not None:
            metrics[f"train_{name}"] = float(value)
    return TrainingOutcome(candidate_id=result.candidate_id, ok=True, s=result.s, s_3d=result.s_3d, metrics=metrics,
                           attempts=attempts, artifact_dir=artifact_dir, worker=worker,
                           program_call=getattr(timing, "call_id", None), env_steps=result.steps.actual)


def untrained_score(artifact_dir: str | None) -> float | None:
    """S of the policy before any training: the first point of the candidate's curve.json when it was evaluated
    at step 0 (both trainers evaluate there), else None."""
    if not artifact_dir:
        return None
    from services.trainer_worker.artifacts import read_curve

    try:
        curve = read_curve(artifact_dir)
    except (OSError, ValueError):
        return None
    first = curve[0] if curve else None
    return float(first.s) if first is not None and first.steps == 0 and first.s is not None else None


def robustness_metrics(result: CandidateResult) -> dict[str, float]:
    """The robustness evaluation as engine metrics: `robust_s_mean`, `robust_s_p10`, `robustness` (S_p10 / S;
    absent when S <= 0) and `robust_s_<i>`, S under perturbed model i (none without the evaluation)."""
    r = getattr(result, "robustness", None)
    if r is None:
        return {}
    metrics = {"robust_s_mean": r.s_mean, "robust_s_p10": r.s_p10, "robust_models": float(r.models)}
    if r.robustness is not None:
        metrics["robustness"] = r.robustness
    metrics.update({f"robust_s_{i}": s for i, s in enumerate(r.s_perturbed)})
    return metrics


def outcome_from_pool_result(r) -> TrainingOutcome:
    """A trainer's PoolResult (services/trainer_worker/pool_result.py) as the engine's outcome; its error says
    how the candidate failed: `failed (time limit): ...`, `rejected design: ...`, `failed: ...`."""
    if r.status == "ok" and r.result is not None:
        return outcome_from_result(r.result, r.artifact_dir, r.attempts, r.worker)
    partial = getattr(r, "partial", None)
    if r.status == "ok" and partial is not None:  # stopped at a halving rung: S there, not a full-budget S
        return TrainingOutcome(candidate_id=r.candidate_id, ok=True, s=partial.s, s_3d=partial.s_3d,
                               metrics={"train_env_steps": float(partial.env_steps)}, attempts=r.attempts,
                               artifact_dir=r.artifact_dir, worker=r.worker, env_steps=partial.env_steps, partial=True)
    detail = r.error or "no detail"
    error = {"timeout": f"failed (time limit): {detail}",
             "rejected": f"rejected {r.rejected_part or 'input'}: {detail}"}.get(r.status, f"failed: {detail}")
    return TrainingOutcome(candidate_id=r.candidate_id, ok=False, attempts=r.attempts, error=error,
                           worker=r.worker)


@dataclass
class WorkerStatus:
    """A worker as GET /api/workers shows it."""

    id: str
    kind: str
    busy: bool = False
    run_id: str | None = None
    candidate_id: str | None = None
    since: datetime | None = None
    candidate_ids: list[str] = field(default_factory=list)
    batch_width: int | None = None
    compiles: int | None = None
    cache_loads: int | None = None
    batches: int | None = None
    last_batch_train_time_s: float | None = None
    restarts: int | None = None
    details: dict = field(default_factory=dict)


class WorkerTrainer:
    """A services/trainer_worker Trainer (batched, local or ray) shared by every run of this process; its
    submissions take turns (a run's round is one submission: one compiled program per batch)."""

    def __init__(self, trainer, mode: str):
        self.mode = mode
        self._trainer = trainer
        self._lock = threading.Lock()
        self._run_of: dict[str, str] = {}  # candidate id -> run id, while it trains

    def train(self, run_id: str, jobs: Sequence[TrainingJob], on_start: OnStart,
              progress: ProgressFn | None = None, on_curve: OnCurve | None = None) -> Iterator[TrainingOutcome]:
        if not jobs:
            return

        def started(candidate_id: str, worker: str) -> None:
            with self._lock:
                self._run_of[candidate_id] = run_id
            on_start(candidate_id, worker)

        def on_progress(event) -> None:
            if progress is not None:
                progress(event)
            if on_curve is not None and getattr(event, "s", None) is not None:  # segmented: after every segment
                on_curve(event.candidate_id, {"steps": event.steps, "total_steps": event.total_steps,
                                              "eval_reward": event.eval_reward, "s": event.s})

        results = self._trainer.submit(list(jobs), on_start=started, progress=on_progress)
        try:
            for r in results:
                with self._lock:
                    self._run_of.pop(r.candidate_id, None)
                yield outcome_from_pool_result(r)
        finally:
            close = getattr(results, "close", None)
            if callable(close):  # a caller that stops iterating ends the batch (the trainer kills its process)
                close()
            with self._lock:
                for job in jobs:
                    self._run_of.pop(job.candidate_id, None)

    def workers(self) -> list[WorkerStatus]:
        with self._lock:
            run_of = dict(self._run_of)
        out = []
        for w in self._trainer.status():
            runs = {run_of[c] for c in w.candidate_ids if c in run_of}
            out.append(WorkerStatus(
                id=w.id, kind=w.kind, busy=w.busy, run_id=next(iter(runs)) if len(runs) == 1 else None,
                candidate_id=w.candidate_ids[0] if w.candidate_ids else None, since=w.since,
                candidate_ids=list(w.candidate_ids), batch_width=w.batch_width, compiles=w.compiles,
                cache_loads=w.cache_loads, batches=w.batches, last_batch_train_time_s=w.last_batch_train_time_s,
                restarts=w.restarts, details={"pid": w.pid, "gpu_ids": list(w.gpu_ids)}))
        return out

    def close(self) -> None:
        self._trainer.close()


class InProcessTrainer:
    """An injected TrainerPort (tests, D2C_TRAINER_FACTORY) for every run of the service. A run's batch goes to
    it whole; runs take turns batch by batch."""

    def __init__(self, trainer: TrainerPort, mode: str = "custom"):
        self.mode = mode
        self._trainer = trainer
        self._lock = threading.Lock()
        self._status = WorkerStatus(id="local-0", kind=mode)

    def train(self, run_id: str, jobs: Sequence[TrainingJob], on_start: OnStart,
              progress: ProgressFn | None = None, on_curve: OnCurve | None = None) -> Iterator[TrainingOutcome]:
        """`progress` and `on_curve` are accepted for the interface's sake: a TrainerPort reports neither."""
        if not jobs:
            return
        # Each outcome is handed on as it arrives (the caller stores it before the next), so a trainer that
        # breaks mid-batch loses none of the candidates it finished; the lock is released when the batch
        # ends or the caller stops iterating.
        with self._lock:
            self._status.busy, self._status.run_id, self._status.since = True, run_id, utcnow()
            self._status.candidate_id = jobs[0].candidate_id
            self._status.candidate_ids = [j.candidate_id for j in jobs]
            try:
                for job in jobs:
                    on_start(job.candidate_id, self._status.id)
                for outcome in self._trainer.train(list(jobs)):
                    yield outcome.model_copy(update={"worker": outcome.worker or self._status.id})
            finally:
                self._status.busy, self._status.run_id, self._status.candidate_id = False, None, None
                self._status.since, self._status.candidate_ids = None, []

    def workers(self) -> list[WorkerStatus]:
        s = self._status
        return [WorkerStatus(id=s.id, kind=s.kind, busy=s.busy, run_id=s.run_id, candidate_id=s.candidate_id,
                             since=s.since, candidate_ids=list(s.candidate_ids))]

    def close(self) -> None:
        close = getattr(self._trainer, "close", None)
        if callable(close):
            close()


TrainerBackend = InProcessTrainer | WorkerTrainer


def trainer_settings(settings: OrchestratorSettings):
    """services/trainer_worker's TrainerSettings for these orchestrator settings."""
    from services.trainer_worker.trainers import TrainerSettings

    kind = settings.trainer_kind
    fields: dict = {"kind": kind, "time_limit_s": settings.training_time_limit_s}
    if kind != "local":
        fields["width"] = settings.batch_width
    if kind == "ray":
        fields.update(workers=settings.workers or None, use_gpus=settings.worker_gpus,
                      ray_address=settings.ray_address)
    return TrainerSettings(**fields)


def build_backend(settings: OrchestratorSettings, trainer: TrainerPort | None = None) -> TrainerBackend:
    """The trainer a service's (or a `d2c run`'s) runs share: an injected one, the D2C_TRAINER_FACTORY one,
    or services/trainer_worker's trainer of `settings.trainer_kind`."""
    if trainer is not None:
        return InProcessTrainer(trainer)
    if settings.trainer_factory:
        return InProcessTrainer(load_trainer_factory(settings.trainer_factory)(settings))
    from services.trainer_worker.trainers import build_trainer

    return WorkerTrainer(build_trainer(trainer_settings(settings)), mode=settings.trainer_kind)


def load_trainer_factory(path: str) -> Callable[[OrchestratorSettings], TrainerPort]:
    import importlib

    module_name, _, attr = path.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"D2C_TRAINER_FACTORY={path!r} cannot be loaded: {exc}") from None
    if not callable(factory):
        raise ValueError(f"D2C_TRAINER_FACTORY={path!r} is not callable")
    return factory
