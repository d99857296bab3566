"""The engine's ports, implemented by the real services: trainers and the reward sandbox.

Kept out of the engine so its logic never imports JAX, Ray or the sandbox.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

from services.orchestrator.engine.ports import TrainingOutcome
from services.trainer_worker.job import TrainingJob
from services.trainer_worker.result import CandidateResult

# Evaluation summary fields the judges and the analysis read (docs/evaluation.md).
_JUDGE_FIELDS = ("forward_velocity", "control_energy", "energy_per_metre", "episode_length", "fall_rate",
                 "uprightness", "displacement", "forward_displacement", "episode_return")


def outcome_from_result(result: CandidateResult, artifact_dir: str, attempts: int = 1) -> TrainingOutcome:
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
    metrics["train_env_steps"] = float(result.steps.actual)
    metrics["train_steps_per_second"] = float(result.timing.steps_per_second)
    metrics["train_wall_time_s"] = float(result.timing.wall_time_s)
    return TrainingOutcome(candidate_id=result.candidate_id, ok=True, s=result.s, s_3d=result.s_3d, metrics=metrics,
                           attempts=attempts, artifact_dir=artifact_dir)


class LocalTrainer:
    """Trains candidates one after another in this process (no Ray): the embedded default.

    With `checks`, each job carries the sandbox report the engine already obtained for its reward,
    so the trainer does not dry-run the program a second time.
    """

    def __init__(self, progress: Callable | None = None, checks: SandboxRewardChecks | None = None):
        self.progress = progress
        self.checks = checks

    def train(self, jobs: Sequence[TrainingJob]) -> Iterator[TrainingOutcome]:
        from services.trainer_worker.errors import CandidateRejected
        from services.trainer_worker.training import train_candidate

        for job in jobs:
            job = with_report(job, self.checks)
            try:
                result = train_candidate(job, self.progress)
            except CandidateRejected as exc:
                yield TrainingOutcome(candidate_id=job.candidate_id, ok=False, error=f"rejected {exc.part}: {exc}")
                continue
            except Exception as exc:  # a crash in one candidate never aborts the run
                yield TrainingOutcome(candidate_id=job.candidate_id, ok=False, error=f"{type(exc).__name__}: {exc}")
                continue
            yield outcome_from_result(result, job.artifact_dir)


class SandboxRewardChecks:
    """Every reward program goes through the sandbox's layers; the report text drives the repair.

    Passing reports are kept (by task and source hash) for the trainers' jobs.
    """

    def __init__(self, dry_run: bool = True):
        self.dry_run = dry_run
        self.reports: dict[tuple[str, str], object] = {}

    def check(self, task: str, source: str) -> list[str] | None:
        from shared.rewards.check import check_source, source_sha256

        report = check_source(source, task, dry_run=self.dry_run)
        if report.ok:
            self.reports[(task, source_sha256(source))] = report
            return None
        return [report.feedback_text()]

    def report_for(self, task: str, source: str):
        from shared.rewards.check import source_sha256

        return self.reports.get((task, source_sha256(source)))


def with_report(job: TrainingJob, checks: SandboxRewardChecks | None) -> TrainingJob:
    if checks is None or job.reward_source is None or job.reward_report is not None:
        return job
    report = checks.report_for(job.task, job.reward_source)
    return job if report is None or not report.complete else job.model_copy(update={"reward_report": report})


class BatchedTrainer:
    """Trains a round's same-task candidates together in one compiled program per task
    (services/trainer_worker/batched: PPO for ant, half_cheetah, swimmer; SAC for hopper, walker2d).
    A batch the batched path cannot take is trained one by one by `LocalTrainer`."""

    def __init__(self, progress: Callable | None = None, checks: SandboxRewardChecks | None = None,
                 width: int | None = None):
        self.progress = progress
        self.checks = checks
        self.width = width
        self._one_by_one = LocalTrainer(progress, checks)

    def train(self, jobs: Sequence[TrainingJob]) -> Iterator[TrainingOutcome]:
        from services.trainer_worker.batched.runner import BatchRejected, TrainingDiverged, train_batch

        jobs = [with_report(job, self.checks) for job in jobs]
        # `width` None: one program of the round's size. A fixed width (e.g. 16 on a GPU) keeps one
        # executable per task across rounds even when candidates were dropped (docs/batched-training.md).
        try:
            results = train_batch(jobs, self.progress, width=self.width)
        except TrainingDiverged as exc:  # the others trained fine: keep them
            for job, result in zip(jobs, exc.results, strict=True):
                if result is None:
                    yield TrainingOutcome(candidate_id=job.candidate_id, ok=False,
                                          error=f"training diverged: {exc.diverged.get(job.candidate_id, 'non-finite')}")
                else:
                    yield outcome_from_result(result, job.artifact_dir)
            return
        except BatchRejected as exc:
            for cid, rejection in exc.rejected.items():
                yield TrainingOutcome(candidate_id=cid, ok=False, error=f"rejected {rejection.part}: {rejection}")
            if exc.accepted:
                yield from self.train(exc.accepted)
            return
        except Exception:  # a batch-level failure: train the candidates separately
            yield from self._one_by_one.train(jobs)
            return
        for job, result in zip(jobs, results, strict=True):
            yield outcome_from_result(result, job.artifact_dir)
