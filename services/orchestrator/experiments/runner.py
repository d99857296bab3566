"""Running an experiment: the searches, then the retrainings, every result in the run database.

1. Each (task, method, seed) search is an Engine run on the database (`DatabaseStepStore`), under a
   deterministic run id, so the API and the dashboard show it and a rerun finds it: a succeeded
   search is skipped, an interrupted one continues through the engine's own resume.
2. The best pair of each search is retrained `repeats` times with fresh seeds (the final
   evaluation), and per task the cross-over's four (morphology, reward) conditions are retrained as
   often. All retrainings of a task go to the trainer in one call (a batched trainer compiles one
   program for them); identical jobs (same task, design, reward, budget and seed) train once.
3. Every outcome is stored as it arrives; a rerun trains only rows still pending.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from services.orchestrator.engine.engine import RunCancelled, candidate_budget
from services.orchestrator.engine.ports import TrainingOutcome
from services.orchestrator.engine.spec import Method
from services.orchestrator.engine.steps import RoundTrainedNothing
from services.orchestrator.experiments.results import (
    D2C,
    DEFAULT,
    ExperimentResults,
    SearchResult,
    load_experiment,
)
from services.orchestrator.experiments.spec import (
    ExperimentSpec,
    check_experiment_id,
    repeat_seeds,
    search_run_id,
)
from services.orchestrator.experiments.store import (
    ExperimentBusy,
    ExperimentStore,
    PlannedTraining,
    new_owner,
)
from services.orchestrator.storage.states import RunState
from services.orchestrator.storage.tables import ExperimentState, TrainingState
from services.orchestrator.wiring import RunParts
from services.trainer_worker.hyperparams import Budget
from services.trainer_worker.job import TrainingJob
from shared.tasks import get_task

Progress = Callable[[str, dict], None]


class ExperimentStopped(RuntimeError):
    """The runner's `should_stop` hook (or a cancelled search) stopped the experiment; all done work is stored."""


class SearchFailed(RuntimeError):
    """A search run raised; the experiment stops there (rerun it to continue the search)."""


def plan_retrainings(spec: ExperimentSpec, experiment_id: str, searches: Sequence[SearchResult],
                     artifact_root: str | Path) -> list[PlannedTraining]:
    """Every retraining row of the experiment, in a fixed order: per task the final evaluation of each
    search with a best pair, then the cross-over (if on and some D2C search found a pair)."""
    root = Path(artifact_root)
    budget = Budget(profile=spec.budget)
    planned: list[PlannedTraining] = []

    def add(task: str, kind: str, method: str | None, morphology: str, reward: str, search_seed: int,
            source: str | None, params: list[float], reward_source: str | None, name: str) -> None:
        for r, seed in enumerate(repeat_seeds(search_seed, spec.repeats)):
            candidate_id = f"{experiment_id}.{task}.{name}.r{r}"
            job = TrainingJob(candidate_id=candidate_id, task=task, params=list(params), reward_source=reward_source,
                              budget=budget, seed=seed, physics=spec.physics, robustness=spec.robustness,
                              artifact_dir=str(root / experiment_id / candidate_id))
            planned.append(PlannedTraining(slot=f"{task}/{name.replace('.', '/')}/r{r}", task=task, kind=kind,
                                           method=method, morphology=morphology, reward=reward,
                                           search_seed=search_seed, source_candidate_id=source, repeat=r, job=job))

    by_key = {(s.task, s.method, s.seed): s for s in searches}
    for task in spec.tasks:
        for _, method, seed in (k for k in spec.searches() if k[0] == task):
            s = by_key.get((task, method.value, seed))
            if s is None or s.best_params is None:
                continue  # no pair to retrain (the search found nothing that trained)
            add(task, "final", s.method, s.method, s.method, seed, s.best_candidate_id, s.best_params,
                s.best_reward_source, f"final.{s.method}.s{seed}")
        if not spec.crossover:
            continue
        best = best_pair(searches, task, D2C)
        if best is None:
            continue
        stock = list(get_task(task).design_space.default)
        for morphology in (D2C, DEFAULT):
            for reward in (D2C, DEFAULT):
                add(task, "crossover", None, morphology, reward, best.seed,
                    best.best_candidate_id if D2C in (morphology, reward) else None,
                    best.best_params if morphology == D2C else stock,
                    best.best_reward_source if reward == D2C else None, f"crossover.{morphology}-{reward}")
    return planned


def best_pair(searches: Sequence[SearchResult], task: str, method: str) -> SearchResult | None:
    """The method's best pair over the search seeds, by search S (ties: the lowest seed)."""
    found = [s for s in searches if s.task == task and s.method == method and s.best_s is not None
             and s.best_params is not None]
    return min(found, key=lambda s: (-s.best_s, s.seed)) if found else None  # type: ignore[operator]


class ExperimentRunner:
    """Carries out experiments with the parts of this process (services/orchestrator/wiring.py): searches are
    ordinary runs of its database, retrainings go to its trainer."""

    def __init__(self, parts: RunParts, progress: Progress | None = None,
                 should_stop: Callable[[], bool] | None = None, lease_s: float = 30.0):
        self.parts = parts
        self.db = parts.db
        self.artifact_root = parts.artifact_root.resolve()
        self.progress = progress or (lambda event, data: None)
        self.should_stop = should_stop
        self.store = ExperimentStore(self.db, lease_s=lease_s)
        self.owner = new_owner()

    def _stopping(self) -> bool:
        return self.should_stop is not None and self.should_stop()

    # ---- entry point -------------------------------------------------------------------------
    def run(self, spec: ExperimentSpec, experiment_id: str) -> ExperimentResults:
        check_experiment_id(experiment_id)
        created = self.store.open(experiment_id, spec)
        self.progress("experiment", {"experiment_id": experiment_id, "resumed": not created,
                                     "searches": len(spec.searches())})
        try:
            self.store.set_stage(experiment_id, "search")
            for task, method, seed in spec.searches():
                self._search(spec, experiment_id, task, method, seed)
            self.store.set_stage(experiment_id, "retraining")
            self._retrain(spec, experiment_id)
        except ExperimentBusy:  # another process is advancing this experiment: its state is that process's
            raise
        except BaseException as exc:  # an interruption too: the experiment is marked, the work is kept
            self.store.finish(experiment_id, ExperimentState.FAILED, f"{type(exc).__name__}: {exc}"[:4000])
            raise
        self.store.finish(experiment_id, ExperimentState.SUCCEEDED)
        results = load_experiment(self.db, experiment_id)
        self.progress("experiment_done", {"experiment_id": experiment_id})
        return results

    # ---- searches ----------------------------------------------------------------------------
    def _search(self, spec: ExperimentSpec, experiment_id: str, task: str, method: Method, seed: int) -> None:
        run_spec = spec.run_spec(task, method, seed)
        run_id = search_run_id(experiment_id, task, method, seed)
        where = {"task": task, "method": method.value, "seed": seed, "run_id": run_id}
        if self._stopping():
            raise ExperimentStopped(f"experiment {experiment_id!r} stopped before search {run_id}")
        if not self.store.open_search(experiment_id, task, method.value, seed, run_id, run_spec,
                                      candidate_budget(run_spec), self.owner):
            self.progress("search_skipped", where)
            return
        self.progress("search", where)
        runs = self.store.runs
        engine = self.parts.engine_for(run_id, should_stop=lambda: self._stopping() or runs.cancel_requested(run_id),
                                       progress=lambda event, data: self.progress(event, {**data, **where}))
        with self.store.heartbeat(self.owner, run_id):
            try:
                outcome = engine.run(run_spec, run_id)
            except RunCancelled as stop:
                cancelled = runs.cancel_requested(run_id)
                # Not back to `queued`: a `d2c serve` on this database would pick the search up on its own.
                runs.finish(run_id, self.owner, RunState.CANCELLED if cancelled else RunState.FAILED,
                            error=None if cancelled else f"the experiment was stopped before {stop.where}")
                raise ExperimentStopped(f"search {run_id} {'was cancelled' if cancelled else 'stopped'} before "
                                        f"{stop.where}") from None
            except RoundTrainedNothing as exc:
                # The method's own outcome, not an interruption: a rerun would replay it and end the same way.
                # The search is failed (no best pair, so no final rows) and the experiment goes on.
                runs.finish(run_id, self.owner, RunState.FAILED, error=str(exc)[:4000])
                self.progress("search_done", {**where, "best_s": None, "error": str(exc)})
                return
            except BaseException as exc:
                runs.finish(run_id, self.owner, RunState.FAILED, error=f"{type(exc).__name__}: {exc}"[:4000])
                if isinstance(exc, Exception):
                    raise SearchFailed(f"search {run_id} failed: {type(exc).__name__}: {exc}") from exc
                raise
        runs.close_rounds(run_id)
        runs.finish(run_id, self.owner, RunState.SUCCEEDED)
        self.progress("search_done", {**where, "best_s": outcome.best.s if outcome.best else None})

    # ---- retrainings -------------------------------------------------------------------------
    def _retrain(self, spec: ExperimentSpec, experiment_id: str) -> None:
        searches = load_experiment(self.db, experiment_id).searches
        planned = plan_retrainings(spec, experiment_id, searches, self.artifact_root)
        self.store.plan(experiment_id, planned, self.artifact_root)
        states = self.store.training_states(experiment_id)
        pending = [p for p in planned if states.get(p.slot) is TrainingState.PENDING]
        self.progress("retraining", {"experiment_id": experiment_id, "rows": len(planned), "pending": len(pending)})
        for task in spec.tasks:
            jobs: dict[str, TrainingJob] = {}  # one job per distinct training (job sha256)
            for p in pending:
                if p.task == task:
                    jobs.setdefault(p.job_sha256, p.job)
            if not jobs:
                continue
            items = list(jobs.items())
            size = spec.max_batch or len(items)
            for start in range(0, len(items), size):
                self._train_batch(experiment_id, task, items[start:start + size])

    def _train_batch(self, experiment_id: str, task: str, items: list[tuple[str, TrainingJob]]) -> None:
        if self._stopping():
            raise ExperimentStopped(f"experiment {experiment_id!r} stopped before retraining {task}")
        sha_of = {job.candidate_id: sha for sha, job in items}
        self.progress("retraining_batch", {"task": task, "jobs": len(items)})
        received: set[str] = set()
        outcomes = self.parts.trainer.train(experiment_id, [self._with_report(job) for _, job in items],
                                            lambda candidate_id, worker: None)
        try:
            for outcome in outcomes:
                sha = sha_of.get(outcome.candidate_id)
                if sha is None:
                    raise RuntimeError(f"the trainer returned an outcome for {outcome.candidate_id!r}, which is not "
                                       "one of the jobs it was given")
                self.store.record(experiment_id, sha, outcome, self.artifact_root)
                received.add(outcome.candidate_id)
                self.progress("retrained", {"task": task, "candidate_id": outcome.candidate_id, "s": outcome.s,
                                            "ok": outcome.ok, "error": outcome.error})
                if len(received) < len(items) and self._stopping():
                    raise ExperimentStopped(f"experiment {experiment_id!r} stopped during the retraining of {task}")
        finally:
            close = getattr(outcomes, "close", None)
            if callable(close):
                close()
        for sha, job in items:  # a trainer that lost a job must say so; never drop a retraining silently
            if job.candidate_id not in received:
                self.store.record(experiment_id, sha, TrainingOutcome(
                    candidate_id=job.candidate_id, ok=False, error="the trainer returned no result"),
                    self.artifact_root)

    def _with_report(self, job: TrainingJob) -> TrainingJob:
        """Attach the reward's passed sandbox report, if one is known, so the trainer does not check it again."""
        if job.reward_source is None or job.reward_report is not None:
            return job
        from shared.rewards.check import source_sha256

        report = self.parts.reward_checks.get(job.task, source_sha256(job.reward_source), True)
        if report is None or not report.ok or not report.complete:
            return job
        return job.model_copy(update={"reward_report": report})
