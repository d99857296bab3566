"""Reading the database into the API's response models."""

from __future__ import annotations

import json
import math
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.orm import Session

from services.orchestrator.api import models as m
from services.orchestrator.api.artifact_paths import ArtifactMissing, ArtifactPathError, resolve_artifact
from services.orchestrator.engine import selection
from services.orchestrator.engine.records import CandidateRecord
from services.orchestrator.engine.records import CandidateState as CandidateRecordState
from services.orchestrator.storage.database import Database
from services.orchestrator.storage.ledger import llm_totals
from services.orchestrator.storage.reward_checks import RewardCheckStore
from services.orchestrator.storage.runs import RunNotFound
from services.orchestrator.storage.states import CandidateState
from services.orchestrator.storage.tables import (
    Artifact,
    Candidate,
    Critique,
    Design,
    Event,
    JudgeCritique,
    RewardProgram,
    Round,
    Run,
)
from shared.scoring import near_untrained
from shared.tasks import get_task


class CandidateNotFound(LookupError):
    def __init__(self, candidate_id: str):
        super().__init__(f"no candidate with id {candidate_id!r}")


class RoundNotFound(LookupError):
    def __init__(self, run_id: str, k: int, rounds: list[int]):
        have = ", ".join(map(str, rounds)) or "none yet"
        super().__init__(f"run {run_id!r} has no round {k}; its rounds so far: {have}")


def run_url(run_id: str) -> str:
    return f"/api/runs/{run_id}"


def candidate_url(candidate_id: str) -> str:
    return f"/api/candidates/{candidate_id}"


def reward_summary(source: str | None) -> str:
    """The docstring's first line, else the program's length; the stock reward says so."""
    if source is None:
        return "the stock reward"
    doc = source.split('"""')
    first = doc[1].strip().splitlines()[0] if len(doc) >= 3 and doc[1].strip() else ""
    return first[:160] or f"{len(source.splitlines())}-line program"


def _finite(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def progress(run: Run) -> m.Progress:
    fraction = min(1.0, run.candidates_done / run.candidate_budget) if run.candidate_budget else 0.0
    return m.Progress(round=run.current_round, rounds=run.rounds, phase=run.current_phase,
                      candidates_done=run.candidates_done, candidates_failed=run.candidates_failed,
                      candidate_budget=run.candidate_budget, fraction=fraction)


def run_summary(run: Run) -> m.RunSummary:
    return m.RunSummary(id=run.id, state=run.state, task=run.task, method=run.method, rounds=run.rounds,
                        designs=run.designs, rewards=run.rewards, budget=run.budget, llm=run.llm, seed=run.seed,
                        created_at=run.created_at, updated_at=run.updated_at, started_at=run.started_at,
                        finished_at=run.finished_at, progress=progress(run), best_s=_finite(run.best_s),
                        best_candidate_id=run.best_candidate_id, error=run.error, url=run_url(run.id))


def run_summaries(db: Database, runs: list[Run]) -> list[m.RunSummary]:
    """Summaries of a page of runs, each with its best candidate's spread of S (one query for the page)."""
    best_ids = [r.best_candidate_id for r in runs if r.best_candidate_id]
    spread: dict[str, float] = {}
    if best_ids:
        with db.read() as session:
            for cid, metrics in session.execute(sa.select(Candidate.id, Candidate.metrics)
                                                .where(Candidate.id.in_(best_ids))):
                value = (metrics or {}).get("score_std")
                if isinstance(value, int | float) and math.isfinite(float(value)):
                    spread[cid] = float(value)
    return [run_summary(r).model_copy(update={"best_s_std": spread.get(r.best_candidate_id or "")}) for r in runs]


def _get_run(session: Session, run_id: str) -> Run:
    run = session.get(Run, run_id)
    if run is None:
        raise RunNotFound(run_id)
    return run


def round_training(candidates: list[Candidate]) -> m.RoundTraining | None:
    """A round's training figures from its candidates' rows: per worker, its compiled-program calls (the
    candidates of one call share its id and its compile count)."""
    trained = [c for c in candidates if c.started_at is not None or c.metrics]
    if not trained:
        return None
    starts = [c.started_at for c in trained if c.started_at is not None]
    ends = [c.finished_at for c in trained if c.finished_at is not None]
    by_worker: dict[str, list[Candidate]] = {}
    for c in trained:
        by_worker.setdefault(c.worker or "unknown", []).append(c)
    workers = []
    for worker, rows in sorted(by_worker.items()):
        batches: dict[tuple, Candidate] = {}
        for c in rows:  # one entry per program call (older rows without one: by the call's shared timing)
            metrics = c.metrics or {}
            key = (c.program_call,) if c.program_call else (metrics.get("train_compile_s"),
                                                            metrics.get("train_batch_wall_time_s"))
            batches.setdefault(key, c)
        counted = [b.metrics.get("train_compiles") for b in batches.values()]
        widths = sorted({int(b.metrics["train_batch_width"]) for b in batches.values()
                         if "train_batch_width" in (b.metrics or {})})
        workers.append(m.WorkerRoundTraining(
            worker=worker, candidates=len(rows), program_calls=len(batches), batch_widths=widths,
            compiles=None if any(x is None for x in counted) else int(sum(counted))))
    compiles = [w.compiles for w in workers]
    return m.RoundTraining(candidates=len(trained),
                           training_s=(max(ends) - min(starts)).total_seconds() if starts and ends else None,
                           compiles=None if any(x is None for x in compiles) else sum(compiles), workers=workers)


def video_of(artifact_root: Path | None, c: Candidate) -> m.VideoOut | None:
    """The candidate's video.json as the API shows it; None when no video was attempted."""
    from services.trainer_worker.rollout_video import VIDEO_STATUS, read_status

    if artifact_root is None:
        return None
    try:
        folder = resolve_artifact(artifact_root, c.artifact_dir, VIDEO_STATUS).parent
    except (ArtifactMissing, ArtifactPathError):
        return None
    status = read_status(folder)
    if status is None:
        return None
    base = f"{candidate_url(c.id)}/artifacts"
    return m.VideoOut(ok=status.ok, error=status.error, frames=status.frames, width=status.width,
                      height=status.height, fps=status.fps, episode_steps=status.episode_steps,
                      video_url=f"{base}/{status.video}" if status.ok and status.video else None,
                      thumbnail_url=f"{base}/{status.thumbnail}" if status.ok and status.thumbnail else None)


def video_files(artifact_root: Path, c: Candidate) -> list[m.ArtifactInfo]:
    """The rendered video's files (written after the candidate's artifacts were recorded), when they exist."""
    from services.trainer_worker.rollout_video import THUMBNAIL, VIDEO

    out = []
    for name, kind in ((VIDEO, "video"), (THUMBNAIL, "thumbnail")):
        try:
            path = resolve_artifact(artifact_root, c.artifact_dir, name)
        except (ArtifactMissing, ArtifactPathError):
            continue
        out.append(m.ArtifactInfo(name=name, kind=kind, size_bytes=path.stat().st_size,
                                  url=f"{candidate_url(c.id)}/artifacts/{name}"))
    return out


def run_detail(db: Database, run_id: str, artifact_root: Path | None = None) -> m.RunDetail:
    with db.read() as session:
        run = _get_run(session, run_id)
        rounds = list(session.scalars(sa.select(Round).where(Round.run_id == run_id).order_by(Round.round)))
        best = session.get(Candidate, run.best_candidate_id) if run.best_candidate_id else None
        candidates_of: dict[int, list[Candidate]] = {}
        for c in session.scalars(sa.select(Candidate).where(Candidate.run_id == run_id)):
            candidates_of.setdefault(c.round, []).append(c)
    totals = llm_totals(db, run_id)
    per_round, so_far = [], None
    for r in rounds:
        if r.best_s is not None:
            so_far = r.best_s if so_far is None else max(so_far, r.best_s)
        per_round.append(m.RoundBest(round=r.round, best_s=_finite(r.best_s), best_so_far=_finite(so_far),
                                     winner_id=r.winner_id, phase=r.phase,
                                     training=round_training(candidates_of.get(r.round, []))))
    best_out = None
    if best is not None and best.s is not None:
        noise = _noise(_finite(best.s), {k: float(v) for k, v in (best.metrics or {}).items()
                                         if isinstance(v, int | float) and math.isfinite(float(v))})
        best_out = m.BestCandidate(candidate_id=best.id, round=best.round, s=best.s, s_3d=_finite(best.s_3d),
                                   params=best.params, url=candidate_url(best.id), **noise,
                                   video=video_of(artifact_root, best))
    summary = run_summary(run)
    estimate, progress = _estimate_and_progress(db, run_id)
    return m.RunDetail(**summary.model_dump(), spec=run.spec, physics=run.spec.get("physics", "reference"), best=best_out, best_per_round=per_round,
                       llm_estimate=estimate, training_progress=progress,
                       llm_usage=m.LLMUsage(calls=totals.calls, cache_hits=totals.cache_hits,
                                            failed_tries=totals.failed_tries, tokens_in=totals.tokens_in,
                                            tokens_out=totals.tokens_out, cost_usd=totals.cost_usd),
                       cancel_requested=run.cancel_requested, executions=run.executions, version=run.version,
                       links={"self": run_url(run.id), "archive": f"{run_url(run.id)}/archive",
                              "events": f"{run_url(run.id)}/events", "cancel": f"{run_url(run.id)}/cancel",
                              "resume": f"{run_url(run.id)}/resume",
                              **{f"round_{r.round}": f"{run_url(run.id)}/rounds/{r.round}" for r in rounds}})


PROGRESS_WINDOW = 2000  # the newest progress events read for a run's detail (a round holds far fewer)


def _estimate_and_progress(db: Database, run_id: str) -> tuple[m.LLMEstimate | None, list[m.TrainingProgress]]:
    with db.read() as session:
        estimate = session.scalars(sa.select(Event).where(Event.run_id == run_id, Event.kind == "llm_estimate")
                                   .order_by(Event.id.desc()).limit(1)).first()
        recent = list(session.scalars(sa.select(Event).where(Event.run_id == run_id, Event.kind == "progress")
                                      .order_by(Event.id.desc()).limit(PROGRESS_WINDOW)))
    latest: dict[str, m.TrainingProgress] = {}
    for event in recent:  # newest first: the first seen of a candidate is its latest
        cid = event.data.get("candidate_id")
        if cid and cid not in latest:
            try:
                latest[cid] = m.TrainingProgress(**event.data, at=event.created_at)
            except ValueError:
                continue
    last_round = max((p.round or 0 for p in latest.values()), default=0)
    progress = sorted((p for p in latest.values() if (p.round or 0) == last_round), key=lambda p: p.candidate_id)
    parsed = None
    if estimate is not None:
        try:
            parsed = m.LLMEstimate.model_validate(estimate.data)
        except ValueError:
            parsed = None
    return parsed, progress


def _noise(s: float | None, metrics: dict[str, float]) -> dict:
    """S's spread and the untrained policy's S (the trainers' `score_std` and `score_untrained`), and the flag."""
    std, untrained = metrics.get("score_std"), metrics.get("score_untrained")
    return {"s_std": std, "s_untrained": untrained, "near_untrained": near_untrained(s, std, untrained)}


def candidate_summary(c: Candidate) -> m.CandidateSummary:
    metrics = {k: float(v) for k, v in (c.metrics or {}).items()
               if isinstance(v, int | float) and math.isfinite(float(v))}
    return m.CandidateSummary(id=c.id, run_id=c.run_id, round=c.round, design_index=c.design_index,
                              reward_index=c.reward_index, state=c.state, s=_finite(c.s), s_3d=_finite(c.s_3d),
                              **_noise(_finite(c.s), metrics),
                              params=list(c.params), reward_summary=reward_summary(c.reward_source),
                              reward_is_stock=c.reward_source is None, error=c.error, attempts=c.attempts,
                              metrics=metrics, url=candidate_url(c.id), picture_url=f"{candidate_url(c.id)}/picture",
                              robustness=robustness_of(metrics))


def robustness_of(metrics: dict[str, float]) -> m.RobustnessOut | None:
    """The robustness fields of a candidate's metrics (services/orchestrator/trainers.robustness_metrics)."""
    if "robust_s_p10" not in metrics:
        return None
    models = int(metrics.get("robust_models", 0))
    per_metre = metrics.get("energy_per_metre")
    return m.RobustnessOut(s_mean=metrics["robust_s_mean"], s_p10=metrics["robust_s_p10"],
                           robustness=metrics.get("robustness"),
                           s_perturbed=[metrics[f"robust_s_{i}"] for i in range(models) if f"robust_s_{i}" in metrics],
                           efficiency=1.0 / per_metre if per_metre else 0.0)


def _ordered(query):
    """Best S first, unscored after, then by round and slot."""
    return query.order_by(Candidate.s.is_(None), Candidate.s.desc(), Candidate.round, Candidate.design_index,
                          Candidate.reward_index, Candidate.id)


def archive(db: Database, run_id: str) -> m.Archive:
    with db.read() as session:
        run = _get_run(session, run_id)
        rows = list(session.scalars(_ordered(sa.select(Candidate).where(Candidate.run_id == run_id))))
    space = get_task(run.task).design_space
    front = selection.pareto_front([_engine_record(c) for c in rows])
    return m.Archive(run_id=run_id, task=run.task, parameter_names=space.names,
                     parameter_bounds=[(p.low, p.high) for p in space.parameters],
                     best_candidate_id=run.best_candidate_id, candidates=[candidate_summary(c) for c in rows],
                     select=str((run.spec or {}).get("select", "s")), pareto_front=[r.candidate_id for r in front])

def _engine_record(c: Candidate) -> CandidateRecord:
    """A stored candidate as the engine's record (what engine/selection.py reads)."""
    state = CandidateRecordState.SUCCEEDED if c.state == CandidateState.SUCCEEDED and c.s is not None \
        else CandidateRecordState.FAILED
    return CandidateRecord(candidate_id=c.id, round=c.round, design_index=c.design_index,
                           reward_index=c.reward_index, params=list(c.params or []), state=state, s=_finite(c.s),
                           metrics={k: float(v) for k, v in (c.metrics or {}).items() if isinstance(v, int | float)})


def importance(db: Database, run_id: str) -> m.ParameterImportance:
    from services.orchestrator.analysis.parameter_importance import METHOD, parameter_importance

    data = archive(db, run_id)
    scored = [c for c in data.candidates if c.s is not None and len(c.params) == len(data.parameter_names)]
    ranked, reason = parameter_importance(data.parameter_names, [c.params for c in scored], [c.s for c in scored])
    return m.ParameterImportance(run_id=run_id, method=METHOD, candidates=len(scored), reason=reason,
                                 parameters=[m.ParameterImportanceItem(name=n, importance=min(1.0, max(0.0, v)))
                                             for n, v in ranked])


EXPORT_FIELDS = ("id", "round", "design_index", "reward_index", "state", "s", "s_std", "s_untrained",
                 "near_untrained", "s_3d", "attempts", "reward_is_stock", "reward_summary", "error")


def export_rows(db: Database, run_id: str) -> tuple[list[str], list[list]]:
    """The run's candidates as one flat table: the fields above, one column per design parameter, then every
    metric any candidate has (sorted by name; empty where a candidate lacks it)."""
    data = archive(db, run_id)
    metric_names = sorted({k for c in data.candidates for k in c.metrics})
    header = [*EXPORT_FIELDS, *data.parameter_names, *metric_names]
    rows = []
    for c in data.candidates:
        row = [getattr(c, f) for f in EXPORT_FIELDS]
        row = [r.value if hasattr(r, "value") else r for r in row]
        params = list(c.params) + [None] * (len(data.parameter_names) - len(c.params))
        rows.append([*row, *params[:len(data.parameter_names)], *(c.metrics.get(k) for k in metric_names)])
    return header, rows


def round_transcript(db: Database, run_id: str, k: int) -> m.RoundTranscript:
    with db.read() as session:
        run = _get_run(session, run_id)
        rnd = session.get(Round, (run_id, k))
        if rnd is None:
            have = list(session.scalars(sa.select(Round.round).where(Round.run_id == run_id).order_by(Round.round)))
            raise RoundNotFound(run_id, k, have)
        designs = list(session.scalars(sa.select(Design).where(Design.run_id == run_id, Design.round == k)
                                       .order_by(Design.phase, Design.index)))
        critiques = {(c.phase, c.index): c.text for c in session.scalars(
            sa.select(Critique).where(Critique.run_id == run_id, Critique.round == k))}
        rewards = list(session.scalars(sa.select(RewardProgram).where(RewardProgram.run_id == run_id,
                                                                      RewardProgram.round == k)
                                       .order_by(RewardProgram.design_index, RewardProgram.index)))
        candidates = list(session.scalars(_ordered(sa.select(Candidate).where(Candidate.run_id == run_id,
                                                                              Candidate.round == k))))
        judges = list(session.scalars(sa.select(JudgeCritique).where(JudgeCritique.run_id == run_id,
                                                                     JudgeCritique.round == k)
                                      .order_by(JudgeCritique.id)))

    def entry(d: Design) -> m.DesignEntry:
        critique_phase = "antithesis" if d.phase == "thesis" else "critique"
        return m.DesignEntry(phase=d.phase, index=d.index, params=d.params, valid=d.valid, description=d.description,
                             attempts=d.attempts, errors=list(d.errors), source=d.source,
                             critique=critiques.get((critique_phase, d.index)),
                             picture_url=(f"{run_url(run_id)}/rounds/{k}/designs/{d.phase}/{d.index}/picture"
                                          if d.valid else None))

    return m.RoundTranscript(
        run_id=run_id, round=k, phase=rnd.phase, started_at=rnd.started_at, finished_at=rnd.finished_at,
        parameter_names=get_task(run.task).design_space.names,
        theses=[entry(d) for d in designs if d.phase == "thesis"],
        syntheses=[entry(d) for d in designs if d.phase == "synthesis"],
        rewards=[m.RewardEntry(design_index=r.design_index, index=r.index, source_code=r.source_code,
                               valid=r.source_code is not None, attempts=r.attempts,
                               first_attempt_ok=r.first_attempt_ok, errors=list(r.errors), model=r.model)
                 for r in rewards],
        candidates=[candidate_summary(c) for c in candidates], winner_id=rnd.winner_id,
        best_s=_finite(rnd.best_s),
        judges=[m.JudgeEntry(persona=j.persona, observation=j.observation, winner_id=j.winner_id) for j in judges])


def design_params(db: Database, run_id: str, k: int, phase: str, index: int) -> tuple[str, list[float]]:
    with db.read() as session:
        run = _get_run(session, run_id)
        design = session.scalars(sa.select(Design).where(Design.run_id == run_id, Design.round == k,
                                                         Design.phase == phase, Design.index == index)).first()
    if design is None or design.params is None:
        raise LookupError(f"run {run_id!r} round {k} has no valid {phase} design {index}")
    return run.task, list(design.params)


def get_candidate(db: Database, candidate_id: str) -> tuple[Candidate, str]:
    with db.read() as session:
        row = session.get(Candidate, candidate_id)
        if row is None:
            raise CandidateNotFound(candidate_id)
        task = session.scalar(sa.select(Run.task).where(Run.id == row.run_id))
    return row, task


def _curve(root: Path, relative_dir: str | None) -> list[m.CurvePointOut]:
    try:
        path = resolve_artifact(root, relative_dir, "curve.json")
        points = json.loads(path.read_text())
    except (ArtifactMissing, ArtifactPathError, ValueError, OSError):
        return []
    out = []
    for p in points if isinstance(points, list) else []:
        try:
            out.append(m.CurvePointOut(steps=int(p["steps"]), eval_reward=float(p["eval_reward"]),
                                       s=None if p.get("s") is None else float(p["s"]), time_s=float(p["time_s"])))
        except (KeyError, TypeError, ValueError):
            continue
    return out


def artifacts(db: Database, candidate_id: str) -> list[m.ArtifactInfo]:
    with db.read() as session:
        files = list(session.scalars(sa.select(Artifact).where(Artifact.candidate_id == candidate_id)
                                     .order_by(Artifact.name)))
    return [m.ArtifactInfo(name=a.name, kind=a.kind, size_bytes=a.size_bytes,
                           url=f"{candidate_url(candidate_id)}/artifacts/{a.name}") for a in files]


def candidate_detail(db: Database, candidate_id: str, artifact_root: Path) -> m.CandidateDetail:
    row, task_name = get_candidate(db, candidate_id)
    task = get_task(task_name)
    with db.read() as session:
        design = session.scalars(sa.select(Design).where(Design.run_id == row.run_id, Design.round == row.round,
                                                         Design.index == row.design_index)
                                 .order_by(Design.phase)).first()  # 'synthesis' sorts before 'thesis'

        reward = session.scalars(sa.select(RewardProgram).where(
            RewardProgram.run_id == row.run_id, RewardProgram.round == row.round,
            RewardProgram.design_index == row.design_index, RewardProgram.index == row.reward_index)).first()
    issues = task.design_space.validate(row.params)
    check = RewardCheckStore(db).latest(task_name, row.reward_sha256) if row.reward_sha256 else None
    stock = row.reward_source is None
    validation = m.ValidationReport(
        design=m.DesignValidation(valid=not issues, issues=[m.DesignIssueOut(**i.model_dump()) for i in issues],
                                  attempts=design.attempts if design else 1,
                                  errors=list(design.errors) if design else []),
        reward=m.RewardValidation(stock=stock, attempts=reward.attempts if reward else (0 if stock else 1),
                                  first_attempt_ok=reward.first_attempt_ok if reward else stock,
                                  errors=list(reward.errors) if reward else [],
                                  check=check.model_dump(mode="json") if check is not None else None))
    with db.read() as session:
        spec = session.scalar(sa.select(Run.spec).where(Run.id == row.run_id)) or {}
    physics = spec.get("physics", "reference")
    try:
        xml = task.design_space.to_xml(row.params, physics)
    except ValueError as exc:
        xml = f"<!-- this design cannot be built: {exc} -->"
    summary = candidate_summary(row)
    return m.CandidateDetail(
        **summary.model_dump(), task=task_name, parameter_names=task.design_space.names,
        design=dict(zip(task.design_space.names, row.params, strict=False)), xml=xml, physics=physics,
        reward_code=row.reward_source if row.reward_source is not None else task.stock_reward_source(),
        rationale=row.rationale, critique=row.critique, validation=validation,
        curve=_curve(artifact_root, row.artifact_dir),
        artifacts=artifacts(db, candidate_id) + video_files(artifact_root, row), video=video_of(artifact_root, row),
        created_at=row.created_at, started_at=row.started_at, finished_at=row.finished_at)

