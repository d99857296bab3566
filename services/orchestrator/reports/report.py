"""Assemble the reports: `build_run_report(run, out_dir)` and `build_experiment_report(results, out_dir)`.

Each writes `report.html` (self-contained), `report.md` and `figures/*.png` into `out_dir` and
returns the paths. What each figure and table shows, and how it is computed, is in docs/reports.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from services.llm_gateway.ledger import summarize
from services.orchestrator.engine.records import CandidateRecord, CandidateState, RoundRecord
from services.orchestrator.engine.spec import Method
from services.orchestrator.reports import figures as fig
from services.orchestrator.reports.document import (
    Code,
    Figure,
    Heading,
    Items,
    Note,
    Report,
    Section,
    Table,
    Text,
    write_report,
)
from services.orchestrator.reports.run_data import RunData, read_json
from shared.tasks import get_task

Renderer = Callable[[str, Sequence[float]], np.ndarray]
RENDER_SIZE = (480, 360)


def render_design_image(task: str, params: Sequence[float]) -> np.ndarray:
    """The design at its initial pose (MuJoCo offscreen); raises shared.render.RenderError without GL."""
    from shared.render import render_design

    return render_design(get_task(task), list(params), width=RENDER_SIZE[0], height=RENDER_SIZE[1])


def fmt(value: float | None, digits: int = 1) -> str:
    """A number for a table: thousands separated, fixed digits; '–' for a missing value."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:,.{digits}f}"


def pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f} %"


def _render_all(renderer: Renderer | None, task: str, items: Sequence[tuple[Sequence[float], str]]
                ) -> tuple[list[tuple[np.ndarray, str]], str | None]:
    """Rendered (image, caption) pairs, or an explanation of why there are none."""
    if renderer is None:
        return [], "designs were not rendered (rendering switched off)"
    images = []
    try:
        for params, caption in items:
            images.append((renderer(task, params), caption))
    except Exception as exc:  # no GL backend on this machine: the report is still useful without pictures
        return [], f"designs could not be rendered: {exc}"
    return images, None


# ---- run report ----------------------------------------------------------------------------------
def run_report(run: RunData, *, default_s: float | None = None, default_source: str = "",
               zero_shot_s: float | None = None, renderer: Renderer | None = render_design_image) -> Report:
    """The report of one run as a `Report` (nothing written)."""
    outcome, spec = run.outcome, run.spec
    if default_s is None and spec.method is Method.DEFAULT and outcome.best is not None:
        default_s, default_source = outcome.best.s, "this run (method default)"
    best = outcome.best
    report = Report(
        title=f"Run report — {run.run_id}",
        subtitle=f"{fig.method_label(spec.method.value)} on {fig.task_label(spec.task)}",
        meta=[("Task", spec.task), ("Method", spec.method.value),
              ("Specification", f"{spec.rounds} rounds × {spec.designs} designs × {spec.rewards} rewards; budget "
                                f"{spec.budget}; LLM {spec.llm}; seed {spec.seed}; top-k {spec.top_k}"),
              ("Candidate budget", f"{len(outcome.archive)} trained of {outcome.candidate_budget}"),
              ("Run id", run.run_id), ("State", run.state), ("Read from", run.source),
              ("Best", f"{best.candidate_id}: S = {fmt(best.s)}, S_3d = {fmt(best.s_3d)}" if best else "none yet")],
        notes=list(run.notes))
    if default_s is not None:
        report.meta.append(("Default S", f"{fmt(default_s)} ({default_source or 'given'})"))
    report.sections.append(_progress_section(outcome, default_s, zero_shot_s))
    report.sections += _design_sections(run, renderer)
    report.sections.append(_reward_section(run))
    report.sections.append(_rounds_section(outcome.rounds, outcome.best_per_round))
    report.sections.append(_candidates_section(outcome.archive))
    report.sections.append(_reliability_section(run))
    report.sections.append(_budget_section(run))
    judges = _judges_section(outcome.rounds)
    if judges is not None:
        report.sections.append(judges)
    return report


def build_run_report(run: RunData, out_dir: str | Path, **options) -> dict[str, Path]:
    """Write the run report (report.html, report.md, figures/) into `out_dir`; see `run_report` for options."""
    return write_report(run_report(run, **options), out_dir)


def candidate_points(archive: Sequence[CandidateRecord]) -> tuple[list[tuple[int, float]], list[int]]:
    """(round, S) of every scored candidate, and the rounds of the failed ones (one entry each)."""
    scored = [(c.round, float(c.s)) for c in archive if c.state is CandidateState.SUCCEEDED and c.s is not None]
    failed = [c.round for c in archive if not (c.state is CandidateState.SUCCEEDED and c.s is not None)]
    return scored, failed


def _progress_section(outcome, default_s: float | None, zero_shot_s: float | None) -> Section:
    section = Section("Best-so-far S over rounds")
    scored, failed = candidate_points(outcome.archive)
    best = sorted(outcome.best_per_round.items())
    if not scored and not failed:
        section.blocks.append(Note("no candidate has been trained yet"))
        return section
    caption = ("Every trained candidate's S (dots), the best S found so far after each round (line)"
               + (", the Default design with the Default reward (dashed)" if default_s is not None else "")
               + (", the zero-shot optimum (dotted)" if zero_shot_s is not None else "")
               + (f"; {len(failed)} failed candidates marked × at 0" if failed else "") + ".")
    section.blocks.append(Figure("best_so_far", fig.best_so_far_figure(
        scored, best, default=default_s, zero_shot=zero_shot_s, failed=failed,
        title=f"{fig.task_label(outcome.spec.task)} — {fig.method_label(outcome.spec.method.value)}"), caption))
    if default_s and best:
        section.blocks.append(Text(f"Best S is {best[-1][1] / default_s:.2f}× the Default score."))
    return section


def _design_sections(run: RunData, renderer: Renderer | None) -> list[Section]:
    outcome, spec = run.outcome, run.spec
    task = get_task(spec.task)
    best = outcome.best
    section = Section("Best design")
    if best is None:
        section.blocks.append(Note("no candidate has a score yet"))
        return [section]
    images, why = _render_all(renderer, spec.task, [(best.params, f"{best.candidate_id[-24:]} · S = {fmt(best.s, 0)}")])
    if images:
        section.blocks.append(Figure("best_design", fig.gallery_figure(images, columns=1),
                                     f"The best design at its initial pose (round {best.round}, S = {fmt(best.s)}).",
                                     alt="rendered best design"))
    elif why:
        section.blocks.append(Note(why))
    rows = []
    for p, value, stock in zip(task.design_space.parameters, best.params, task.design_space.default, strict=True):
        change = (value - stock) / stock if stock else None
        rows.append([p.name, fmt(value, 3), fmt(stock, 3), "–" if change is None else f"{100 * change:+.0f} %",
                     f"[{p.low:g}, {p.high:g}]", p.unit, p.meaning])
    section.blocks.append(Table(["Parameter", "Value", "Stock", "Change", "Bounds", "Unit", "Meaning"], rows,
                                caption="The best design's parameters against the stock design.",
                                numeric=[False, True, True, True]))
    if best.rationale:
        section.blocks.append(Items([("Design rationale", best.rationale)]))
    curve = _training_curve(run, best)
    if curve:
        section.blocks.append(Figure("training_curve", fig.training_curve_figure(
            {best.candidate_id[-24:]: curve}, title="Training curve of the best candidate"),
            "S of the policy at each evaluation during training (from the candidate's curve.json)."))
    sections = [section]
    winners = [(r, next((c for c in r.candidates if c.candidate_id == r.winner_id), None)) for r in outcome.rounds]
    winners = [(r, c) for r, c in winners if c is not None]
    if len(winners) > 1:
        gallery = Section("Round winners")
        images, why = _render_all(renderer, spec.task, [(c.params, f"round {r.round} · S = {fmt(c.s, 0)}")
                                                        for r, c in winners])
        if images:
            gallery.blocks.append(Figure("round_winners", fig.gallery_figure(images, columns=min(4, len(images))),
                                         "The winner of each round (argmax S among the round's candidates), "
                                         "rendered at its initial pose.", alt="gallery of round winners"))
        elif why:
            gallery.blocks.append(Note(why))
        sections.append(gallery)
    return sections


def _training_curve(run: RunData, candidate: CandidateRecord) -> list[tuple[int, float]]:
    folder = run.artifact_dir(candidate)
    points = read_json(folder / "curve.json") if folder else None
    if not isinstance(points, list):
        return []
    return [(int(p["steps"]), float(p["s"])) for p in points if isinstance(p, dict) and p.get("s") is not None]


def _reward_section(run: RunData) -> Section:
    best = run.outcome.best
    section = Section("Best reward program")
    if best is None:
        section.blocks.append(Note("no candidate has a score yet"))
    elif best.reward_source is None:
        section.blocks.append(Text("The best candidate was trained on the task's stock reward:"))
        section.blocks.append(Code(get_task(run.spec.task).stock_reward_source()))
    else:
        section.blocks.append(Code(best.reward_source, caption=f"Reward program of {best.candidate_id}."))
    return section


def _rounds_section(rounds: Sequence[RoundRecord], best_per_round: dict[int, float]) -> Section:
    rows = []
    for r in rounds:
        winner = next((c for c in r.candidates if c.candidate_id == r.winner_id), None)
        failed = sum(1 for c in r.candidates if c.state is not CandidateState.SUCCEEDED)
        rows.append([str(r.round), str(len(r.candidates)), str(failed), fmt(winner.s if winner else None),
                     fmt(winner.s_3d if winner else None), fmt(best_per_round.get(r.round)),
                     r.winner_id or "–"])
    section = Section("Rounds", [Table(["Round", "Candidates", "Failed", "Winner S", "Winner S_3d", "Best so far S",
                                        "Winner"], rows, numeric=[True] * 6,
                                       caption="Per round: candidates trained, the round winner and the best S "
                                               "found up to that round.")])
    for r in rounds:
        for note in r.notes:
            section.blocks.append(Note(f"Round {r.round}: {note}"))
    return section


def _candidates_section(archive: Sequence[CandidateRecord]) -> Section:
    ordered = sorted(archive, key=lambda c: (c.round, -c.score, c.candidate_id))
    rows = [[c.candidate_id, str(c.round), str(c.design_index), str(c.reward_index), fmt(c.s), fmt(c.s_3d),
             c.state.value, c.error or ""] for c in ordered]
    return Section("Candidates", [Table(["Candidate", "Round", "Design", "Reward", "S", "S_3d", "State", "Error"],
                                        rows, numeric=[False, True, True, True, True, True],
                                        caption="Every candidate of the run, by round and S.")])


def _reliability_section(run: RunData) -> Section:
    stats = run.outcome.reliability
    rates = stats.rates()
    rows = [
        ["Reward programs generated", str(stats.reward_programs)],
        ["… compiled and passed the checks at the first attempt", f"{stats.reward_first_attempt_ok} "
                                                                  f"({pct(rates['reward_first_attempt_compile_rate'])})"],
        ["… repaired after a failed first attempt", f"{stats.reward_repaired} "
                                                    f"({pct(rates['reward_repair_success_rate'])} of those that failed)"],
        ["… discarded after every repair failed", str(stats.reward_discarded)],
        ["Design proposals", str(stats.design_proposals)],
        ["… valid at the first attempt", f"{stats.design_first_attempt_ok} "
                                         f"(rejection rate {pct(rates['design_rejection_rate'])})"],
        ["… discarded (still invalid after repairs)", str(stats.design_discarded)],
        ["Candidates trained", str(stats.candidates)],
        ["… failed in training", str(stats.candidates_failed)],
        ["Candidate discard rate", pct(rates["candidate_discard_rate"])],
    ]
    return Section("Reliability", [Table(["Measure", "Value"], rows, numeric=[False, True],
                                         caption="The paper's reliability numbers for this run.")])


def _budget_section(run: RunData) -> Section:
    section = Section("LLM budget")
    totals = summarize(run.ledger).get(run.run_id)
    if totals is None:
        section.blocks.append(Note("no LLM ledger entries were found for this run"))
        return section
    rows = []
    for row in [*totals.components, totals.total]:
        label = "Total" if row is totals.total else row.label
        rows.append([label, fmt(row.calls_per_round), fmt(row.tokens_in_per_call, 0), fmt(row.tokens_out_per_call, 0),
                     str(row.requests), str(row.calls), str(row.repairs), str(row.cache_hits), str(row.failed_tries),
                     fmt(row.cost_usd, 4)])
    section.blocks.append(Table(
        ["Component", "Calls/round", "Tokens/call in", "Tokens/call out", "Requests", "Calls", "Repairs", "Cache hits",
         "Failed tries", "Cost (USD)"], rows, numeric=[False] + [True] * 9,
        caption=f"From the gateway's ledger over {totals.rounds} rounds; calls are answered tries (first answers "
                "and repairs, cache hits included), tokens per call are means over those calls."))
    return section


def _judges_section(rounds: Sequence[RoundRecord]) -> Section | None:
    judged = [r for r in rounds if r.judges]
    if not judged:
        return None
    section = Section("Judges' critiques")
    for r in judged:
        section.blocks.append(Heading(f"Round {r.round} (winner {r.winner_id or '–'})"))
        section.blocks.append(Items([(j.persona, j.observation or "nothing notable") for j in r.judges]))
    return section
