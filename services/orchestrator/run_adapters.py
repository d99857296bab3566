"""The engine's ports as one run of the service sees them: each records what the dashboard shows.

- `PhaseTrackingLLM`: the gateway; marks the round and phase a batch of requests belongs to.
- `RecordingRewardChecks`: the reward sandbox; keeps each full report (the validation report) and
  reuses a stored verdict for the same program text instead of dry-running it again.
- `RunTrainer`: the service's trainer; registers candidates (pending), marks them training when a
  trainer takes them, hands the trainer the program's passed report so it is not checked twice, and
  renders each trained candidate's rollout video once the engine has stored its outcome.
- `RunProgress`: the engine's progress events.
- `TrainingProgress`: the trainer's progress events (phase, steps, cache hit) into the run's event stream.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Sequence

from services.llm_gateway import LLMRequest, LLMResult
from services.orchestrator.engine.ports import TrainingOutcome
from services.orchestrator.storage.candidates import CandidateStore
from services.orchestrator.storage.reward_checks import RewardCheckStore
from services.orchestrator.storage.runs import RunStore
from services.orchestrator.storage.states import RoundPhase
from services.orchestrator.trainers import TrainerBackend, progress_data
from services.trainer_worker.job import TrainingJob
from services.trainer_worker.progress import ProgressEvent, ProgressFn, RateTracker
from shared.rewards.report import CheckReport, Kind

# Verdicts that say something about the machine, not the program: never reused.
_TRANSIENT = {Kind.INTERNAL_ERROR, Kind.TIMEOUT, Kind.MEMORY_LIMIT, Kind.CRASH}
_PHASES = {p.value for p in RoundPhase}
logger = logging.getLogger("d2c.runs")


class RunContext:
    """What the adapters of one run share: its id and the round it is in."""

    def __init__(self, run_id: str):
        self.run_id = run_id
        self.round = 1


class PhaseTrackingLLM:
    def __init__(self, gateway, runs: RunStore, context: RunContext):
        self.gateway = gateway
        self.runs = runs
        self.context = context

    def _mark(self, requests: Sequence[LLMRequest]) -> None:
        if requests and requests[0].phase in _PHASES:
            self.context.round = requests[0].round
            self.runs.set_phase(self.context.run_id, requests[0].round, RoundPhase(requests[0].phase))

    def complete(self, request: LLMRequest) -> LLMResult:
        self._mark([request])
        return self.gateway.complete(request)

    def complete_many(self, requests: Sequence[LLMRequest]) -> list[LLMResult]:
        self._mark(requests)
        return self.gateway.complete_many(requests)


class RecordingRewardChecks:
    def __init__(self, store: RewardCheckStore, dry_run: bool = True):
        self.store = store
        self.dry_run = dry_run

    def report(self, task: str, source: str) -> CheckReport:
        from shared.rewards.check import check_source, source_sha256

        stored = self.store.get(task, source_sha256(source), self.dry_run)
        if stored is not None and stored.kind not in _TRANSIENT:
            return stored
        report = check_source(source, task, dry_run=self.dry_run)
        self.store.put(report, self.dry_run)
        return report

    def check(self, task: str, source: str) -> list[str] | None:
        report = self.report(task, source)
        return None if report.ok else [report.feedback_text()]


class RunTrainer:
    def __init__(self, backend: TrainerBackend, candidates: CandidateStore,
                 reward_checks: RewardCheckStore, context: RunContext, progress: ProgressFn | None = None,
                 render_videos: bool = False):
        self.render_videos = render_videos
        self.backend = backend
        self.candidates = candidates
        self.reward_checks = reward_checks
        self.context = context
        self.progress = progress

    def _with_report(self, job: TrainingJob) -> TrainingJob:
        if job.reward_source is None or job.reward_report is not None:
            return job
        from shared.rewards.check import source_sha256

        report = self.reward_checks.get(job.task, source_sha256(job.reward_source), True)
        if report is None or not report.complete:
            return job  # the trainer checks the program itself
        return job.model_copy(update={"reward_report": report})

    def train(self, jobs: Sequence[TrainingJob]) -> Iterator[TrainingOutcome]:
        run_id = self.context.run_id
        self.candidates.register(run_id, jobs, self.context.round)
        prepared = [self._with_report(j) for j in jobs]
        outcomes = self.backend.train(run_id, prepared,
                                      lambda candidate_id, worker: self.candidates.mark_training(run_id, candidate_id,
                                                                                                 worker),
                                      progress=self.progress,
                                      on_curve=lambda candidate_id, point: self.candidates.curve_point(
                                          run_id, candidate_id, point))
        try:
            for outcome in outcomes:
                yield outcome
                # After the yield: the engine has stored the outcome, so the video never delays or fails it
                # (training ran in the trainer's process; this is MuJoCo's CPU renderer, in this one).
                if self.render_videos and outcome.ok and outcome.artifact_dir:
                    from services.trainer_worker.rollout_video import render_candidate_video

                    render_candidate_video(outcome.artifact_dir)
        finally:
            outcomes.close()  # a caller that stops iterating ends the batch (as `yield from` would)


class TrainingProgress:
    """The trainer's progress events of one run: kept in its event stream (kind `progress`: every phase
    change, then at most one per candidate every `interval_s`), and handed to `forward` (`d2c run`'s
    display) as the engine-style event `candidate_progress`, each one."""

    def __init__(self, runs: RunStore, context: RunContext, forward=None, interval_s: float = 2.0,
                 clock=time.monotonic):
        self.runs = runs
        self.context = context
        self.forward = forward
        self.interval_s = interval_s
        self.clock = clock
        self._last: dict[str, tuple[str, float]] = {}  # candidate id -> (phase, when stored)
        self.rates = RateTracker()

    def __call__(self, event: ProgressEvent) -> None:
        data = progress_data(self.rates(event), self.context.round)
        now = self.clock()
        last = self._last.get(event.candidate_id)
        if last is None or last[0] != event.phase or now - last[1] >= self.interval_s:
            self._last[event.candidate_id] = (event.phase, now)
            try:
                self.runs.event(self.context.run_id, "progress", data)
            except Exception:  # progress is for watching: a busy database never stops a training
                logger.exception("run %s: could not store a progress event", self.context.run_id)
        if self.forward is not None:
            self.forward("candidate_progress", data)


class RunProgress:
    def __init__(self, runs: RunStore, context: RunContext):
        self.runs = runs
        self.context = context

    def __call__(self, event: str, data: dict) -> None:
        if event == "round":
            self.context.round = data["round"]
            self.runs.set_phase(self.context.run_id, data["round"], RoundPhase(data["phase"]))
        elif event == "training":
            self.context.round = data["round"]
            self.runs.set_phase(self.context.run_id, data["round"], RoundPhase.TRAINING)
        elif event == "rung":  # successive halving: who continues past a rung
            self.runs.event(self.context.run_id, "rung", data)
