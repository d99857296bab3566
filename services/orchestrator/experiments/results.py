"""The read side of experiments: what a stored experiment found, as the paper's tables need it.

- per search (task, method, seed): the best pair by S, best-so-far S per round, and the
  Default-normalised score (best S / best S of the Default search of the same task and seed);
- the final evaluation (the best pair of each search retrained R times) and the cross-over study
  ({Default, D2C} morphology × {Default, D2C} reward, R times each), with mean ± sample std;
- Δ_int from the four cross-over means, and Welch t-tests with Hedges' g of each method against
  D2C on the normalised per-seed scores, Benjamini–Hochberg adjusted over all (task, method) pairs.

Everything is computed from stored data (the engine's steps and the retraining rows), never copied.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from datetime import datetime
from typing import Literal

import sqlalchemy as sa
from pydantic import BaseModel

from services.orchestrator.analysis.statistics import benjamini_hochberg, compare
from services.orchestrator.engine.archive import Archive
from services.orchestrator.engine.records import CandidateRecord
from services.orchestrator.experiments.spec import ExperimentSpec, search_run_id
from services.orchestrator.storage.database import Database
from services.orchestrator.storage.states import RunState
from services.orchestrator.storage.tables import (
    EngineStep,
    Experiment,
    ExperimentSearch,
    ExperimentTraining,
    Run,
    TrainingState,
)

DEFAULT = "default"
D2C = "d2c"
NOT_STARTED = "not_started"  # the state of a planned search that has no run yet


class ExperimentNotFound(LookupError):
    def __init__(self, experiment_id: str, known: list[str] | None = None):
        listing = f"; stored experiments: {', '.join(known) if known else 'none'}" if known is not None else ""
        super().__init__(f"no experiment with id {experiment_id!r}{listing}")
        self.experiment_id = experiment_id


class SearchResult(BaseModel):
    """One (task, method, seed) search."""

    task: str
    method: str
    seed: int
    run_id: str
    state: str  # the run's state (queued, running, succeeded, failed, cancelled) or not_started
    best_candidate_id: str | None = None
    best_s: float | None = None
    best_s_3d: float | None = None
    best_per_round: list[float | None] = []  # best-so-far S after each round (round 1 first)
    normalised: float | None = None  # best_s / Default best_s of the same task and seed
    best_params: list[float] | None = None
    best_reward_source: str | None = None  # None: the task's stock reward (or no best yet)
    candidates: int = 0  # trained candidates stored (succeeded and failed)
    candidates_failed: int = 0


class Retraining(BaseModel):
    """One retrained pair, R repeats."""

    task: str
    kind: Literal["final", "crossover"]
    method: str | None  # the searched method (kind=final)
    morphology: str  # "default" | "d2c" (crossover) or the method name (final)
    reward: str
    params: list[float]
    reward_source: str | None
    seeds: list[int]
    scores: list[float | None]
    scores_3d: list[float | None]
    mean: float | None  # over the finished repeats
    std: float | None  # sample std (ddof=1); None with fewer than 2 finished repeats
    search_seed: int  # the search the pair came from (its seed also derives the repeats' seeds)
    source_candidate_id: str | None = None  # the search candidate the pair is (None: the stock pair)
    candidate_ids: list[str] = []  # the trained job of each repeat (shared where two rows are one job)
    states: list[str] = []
    errors: list[str | None] = []
    normalised: float | None = None  # mean / the matching Default mean (final: same seed; crossover: Def/Def)

    @property
    def finished(self) -> int:
        return sum(1 for s in self.scores if s is not None)


class ExperimentResults(BaseModel):
    experiment_id: str
    spec: ExperimentSpec
    searches: list[SearchResult]
    final: list[Retraining]
    crossover: list[Retraining]
    name: str = ""
    state: str = "running"
    stage: str = "search"
    error: str | None = None
    created_at: datetime | None = None
    finished_at: datetime | None = None

    # ---- look-ups ----------------------------------------------------------------------------
    def search(self, task: str, method: str, seed: int) -> SearchResult | None:
        return next((s for s in self.searches if (s.task, s.method, s.seed) == (task, method, seed)), None)

    def crossover_cell(self, task: str, morphology: str, reward: str) -> Retraining | None:
        return next((r for r in self.crossover if (r.task, r.morphology, r.reward) == (task, morphology, reward)),
                    None)

    # ---- the paper's numbers -----------------------------------------------------------------
    def normalised_scores(self, task: str, method: str) -> list[float]:
        """Default-normalised best S of each search seed (seed order; seeds without one are left out)."""
        return [s.normalised for s in sorted(self.searches, key=lambda s: s.seed)
                if s.task == task and s.method == method and s.normalised is not None]

    def normalised_summary(self, task: str, method: str) -> tuple[float | None, float | None, int]:
        """(mean, sample std, n) of the normalised per-seed scores; std None below 2 seeds."""
        values = self.normalised_scores(task, method)
        return _mean_std(values) + (len(values),)

    def delta_int(self, task: str) -> float | None:
        """S(D2C,D2C) − S(D2C,Def) − S(Def,D2C) + S(Def,Def), from the four cross-over means."""
        means = []
        for morphology, reward in ((D2C, D2C), (D2C, DEFAULT), (DEFAULT, D2C), (DEFAULT, DEFAULT)):
            cell = self.crossover_cell(task, morphology, reward)
            if cell is None or cell.mean is None:
                return None
            means.append(cell.mean)
        return means[0] - means[1] - means[2] + means[3]

    def comparisons(self, task: str, against: str = D2C) -> list[dict]:
        """Welch t-test and Hedges' g of `against` (a) versus each other method (b) on `task`.

        Benjamini–Hochberg runs over every (task, method) pair of the experiment, as the paper's
        15 tests (5 tasks × 3 baselines). Default is not tested: its normalised score is 1 by
        construction. A test needs at least 2 normalised seeds on each side; otherwise p and g are
        None (and the test still counts towards BH's m).
        """
        methods = [m.value for m in self.spec.methods]
        if against not in methods:
            raise ValueError(f"against={against!r} is not a method of this experiment ({', '.join(methods)})")
        pairs = [(t, m) for t in self.spec.tasks for m in methods if m not in (against, DEFAULT)]
        rows = []
        for t, m in pairs:
            a, b = self.normalised_scores(t, against), self.normalised_scores(t, m)
            row: dict = {"task": t, "method": m, "against": against, "n_a": len(a), "n_b": len(b),
                         "mean_a": statistics.fmean(a) if a else None, "mean_b": statistics.fmean(b) if b else None,
                         "t": None, "df": None, "p": None, "hedges_g": None}
            if len(a) >= 2 and len(b) >= 2:
                c = compare(a, b)
                row.update(t=c.t, df=c.df, p=c.p, hedges_g=c.hedges_g)
            rows.append(row)
        for row, (adjusted, significant) in zip(rows, benjamini_hochberg([r["p"] for r in rows]), strict=True):
            row["p_adjusted"] = adjusted
            row["significant"] = significant
        return [r for r in rows if r["task"] == task]


# ---- loading -----------------------------------------------------------------------------------------
def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    return statistics.fmean(values), (statistics.stdev(values) if len(values) >= 2 else None)


def _best_per_round(archive: Archive) -> list[float | None]:
    by_round = archive.best_per_round()
    last = max((e.round for e in archive.entries), default=0)
    return [by_round.get(k) for k in range(1, last + 1)]


def _search_results(session, spec: ExperimentSpec, experiment_id: str) -> list[SearchResult]:
    rows = {(r.task, r.method, r.seed): r.run_id for r in session.scalars(
        sa.select(ExperimentSearch).where(ExperimentSearch.experiment_id == experiment_id))}
    run_ids = list(rows.values())
    states = dict(session.execute(sa.select(Run.id, Run.state).where(Run.id.in_(run_ids))).all()) if run_ids else {}
    records: dict[str, list[CandidateRecord]] = defaultdict(list)
    if run_ids:
        steps = session.execute(sa.select(EngineStep.run_id, EngineStep.key, EngineStep.payload)
                                .where(EngineStep.run_id.in_(run_ids), EngineStep.key.like("r%/train/%"))
                                .order_by(EngineStep.run_id, EngineStep.key)).all()
        for step in steps:
            records[step.run_id].append(CandidateRecord.model_validate_json(step.payload))
    out = []
    for task, method, seed in spec.searches():
        run_id = rows.get((task, method.value, seed))
        if run_id is None:
            out.append(SearchResult(task=task, method=method.value, seed=seed, state=NOT_STARTED,
                                    run_id=search_run_id(experiment_id, task, method, seed)))
            continue
        # In the engine's order (the archive's ranking itself breaks ties by candidate id).
        archive = Archive(sorted(records.get(run_id, []), key=lambda c: (c.round, c.design_index, c.reward_index)))
        best = archive.best()
        state = states.get(run_id)
        out.append(SearchResult(
            task=task, method=method.value, seed=seed, run_id=run_id,
            state=state.value if state is not None else "missing",
            best_candidate_id=best.candidate_id if best else None, best_s=best.s if best else None,
            best_s_3d=best.s_3d if best else None, best_per_round=_best_per_round(archive),
            best_params=list(best.params) if best else None, best_reward_source=best.reward_source if best else None,
            candidates=len(archive.entries), candidates_failed=len(archive.entries) - len(archive.scored())))
    defaults = {(s.task, s.seed): s.best_s for s in out if s.method == DEFAULT}
    for s in out:
        reference = defaults.get((s.task, s.seed))
        if s.best_s is not None and reference is not None and reference > 0 and math.isfinite(reference):
            s.normalised = s.best_s / reference
    return out


def _retrainings(session, spec: ExperimentSpec, experiment_id: str) -> tuple[list[Retraining], list[Retraining]]:
    rows = list(session.scalars(sa.select(ExperimentTraining).where(ExperimentTraining.experiment_id == experiment_id)
                                .order_by(ExperimentTraining.id)))
    groups: dict[tuple, list[ExperimentTraining]] = defaultdict(list)
    for row in rows:
        groups[(row.task, row.kind, row.method, row.morphology, row.reward, row.search_seed)].append(row)
    final, crossover = [], []
    for (task, kind, method, morphology, reward, search_seed), members in groups.items():
        members.sort(key=lambda r: r.repeat)
        scores = [r.s if r.state is TrainingState.SUCCEEDED else None for r in members]
        mean, std = _mean_std([s for s in scores if s is not None])
        item = Retraining(
            task=task, kind=kind, method=method, morphology=morphology, reward=reward, params=members[0].params,
            reward_source=members[0].reward_source, seeds=[r.seed for r in members], scores=scores,
            scores_3d=[r.s_3d if r.state is TrainingState.SUCCEEDED else None for r in members], mean=mean, std=std,
            search_seed=search_seed, source_candidate_id=members[0].source_candidate_id,
            candidate_ids=[r.candidate_id for r in members], states=[r.state.value for r in members],
            errors=[r.error for r in members])
        (final if kind == "final" else crossover).append(item)
    task_order = {t: i for i, t in enumerate(spec.tasks)}
    method_order = {m.value: i for i, m in enumerate(spec.methods)}
    final.sort(key=lambda r: (task_order.get(r.task, 0), method_order.get(r.method or "", 0), r.search_seed))
    crossover.sort(key=lambda r: (task_order.get(r.task, 0), r.morphology != D2C, r.reward != D2C))
    default_final = {(r.task, r.search_seed): r.mean for r in final if r.method == DEFAULT}
    default_cross = {r.task: r.mean for r in crossover if (r.morphology, r.reward) == (DEFAULT, DEFAULT)}
    for r in final:
        _normalise(r, default_final.get((r.task, r.search_seed)))
    for r in crossover:
        _normalise(r, default_cross.get(r.task))
    return final, crossover


def _normalise(item: Retraining, reference: float | None) -> None:
    if item.mean is not None and reference is not None and reference > 0:
        item.normalised = item.mean / reference


def load_experiment(db: Database, experiment_id: str) -> ExperimentResults:
    with db.read() as session:
        row = session.get(Experiment, experiment_id)
        if row is None:
            known = list(session.scalars(sa.select(Experiment.id).order_by(Experiment.created_at)))
            raise ExperimentNotFound(experiment_id, known)
        spec = ExperimentSpec.model_validate(row.spec)
        searches = _search_results(session, spec, experiment_id)
        final, crossover = _retrainings(session, spec, experiment_id)
        return ExperimentResults(experiment_id=experiment_id, spec=spec, searches=searches, final=final,
                                 crossover=crossover, name=row.name, state=row.state.value, stage=row.stage,
                                 error=row.error, created_at=row.created_at, finished_at=row.finished_at)


def list_experiments(db: Database) -> list[dict]:
    """Every stored experiment, newest first, with its progress."""
    with db.read() as session:
        experiments = list(session.scalars(sa.select(Experiment).order_by(Experiment.created_at.desc(),
                                                                          Experiment.id.desc())))
        searches = dict(session.execute(
            sa.select(ExperimentSearch.experiment_id, sa.func.count())
            .join(Run, Run.id == ExperimentSearch.run_id).where(Run.state == RunState.SUCCEEDED)
            .group_by(ExperimentSearch.experiment_id)).all())
        trainings = {r[0]: (r[1], r[2]) for r in session.execute(
            sa.select(ExperimentTraining.experiment_id, sa.func.count(),
                      sa.func.count().filter(ExperimentTraining.state != TrainingState.PENDING))
            .group_by(ExperimentTraining.experiment_id)).all()}
    out = []
    for e in experiments:
        spec = ExperimentSpec.model_validate(e.spec)
        total, done = trainings.get(e.id, (0, 0))
        out.append({"id": e.id, "name": e.name, "state": e.state.value, "stage": e.stage, "tasks": spec.tasks,
                    "methods": [m.value for m in spec.methods], "seeds": spec.seeds, "repeats": spec.repeats,
                    "crossover": spec.crossover, "searches_done": int(searches.get(e.id, 0)),
                    "searches_total": len(spec.searches()), "trainings_done": int(done),
                    "trainings_total": int(total), "error": e.error,
                    "created_at": e.created_at.isoformat(), "finished_at": e.finished_at.isoformat()
                    if e.finished_at else None})
    return out
