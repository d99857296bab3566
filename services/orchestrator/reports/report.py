"""Assemble the reports: `build_run_report(run, out_dir)` and `build_experiment_report(results, out_dir)`.

Each writes `report.html` (self-contained), `report.md` and `figures/*.png` into `out_dir` and
returns the paths. What each figure and table shows, and how it is computed, is in docs/reports.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from services.llm_gateway.ledger import summarize
from services.orchestrator.analysis.hypervolume import hypervolume
from services.orchestrator.engine import selection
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
    Video,
    write_report,
)
from services.orchestrator.reports.run_data import RunData, read_json
from shared.scoring import S_DEFINITION, near_untrained
from shared.tasks import get_task
from shared.wording import shape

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


def s_pm(c: CandidateRecord | None, digits: int = 1) -> str:
    """S ± its standard deviation over the evaluation episodes (the trainers' `score_std`), as text."""
    if c is None or c.s is None:
        return "–"
    std = c.metrics.get("score_std")
    return fmt(c.s, digits) if std is None else f"{fmt(c.s, digits)} ± {fmt(std, digits)}"


def is_near_untrained(c: CandidateRecord | None) -> bool | None:
    if c is None:
        return None
    return near_untrained(c.s, c.metrics.get("score_std"), c.metrics.get("score_untrained"))


def noise_note(c: CandidateRecord | None, what: str) -> Note | None:
    """A warning when `c`'s S is within noise of its untrained policy's."""
    if not is_near_untrained(c):
        return None
    return Note(f"{what} ({c.candidate_id}) has S = {s_pm(c)}, within one standard deviation of its untrained "
                f"policy's S = {fmt(c.metrics.get('score_untrained'))}: training did not beat the untrained policy "
                "beyond noise, so this S says little about the design or the reward.")


def _candidate_video(run: RunData, c: CandidateRecord, name: str, caption: str, render: bool) -> Video | str:
    """The candidate's rollout video (rollout.mp4 + rollout.webp of its artifact folder), rendered into a temporary
    folder when it is missing and `render` allows; else the reason there is none."""
    import tempfile

    from services.trainer_worker.rollout_video import THUMBNAIL, VIDEO, read_status, render_candidate_video

    folder = run.artifact_dir(c)
    if folder is None:
        return f"no video of {c.candidate_id}: its artifact folder is not on this machine"
    status = read_status(folder)
    if status is not None and status.ok and (folder / VIDEO).is_file() and (folder / THUMBNAIL).is_file():
        return Video(name, (folder / VIDEO).read_bytes(), (folder / THUMBNAIL).read_bytes(), caption,
                     status.width, status.height)
    if not render:
        return f"no video of {c.candidate_id}: {status.error if status else 'not rendered'} (rendering switched off)"
    with tempfile.TemporaryDirectory(prefix="d2c-report-video-") as tmp:
        status = render_candidate_video(folder, out_dir=tmp)  # the artifact folder is only read
        if not status.ok:
            return f"no video of {c.candidate_id}: {status.error}"
        return Video(name, (Path(tmp) / VIDEO).read_bytes(), (Path(tmp) / THUMBNAIL).read_bytes(), caption,
                     status.width, status.height)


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
              ("Specification", f"{shape(spec.rounds, spec.designs, spec.rewards)}; budget "
                                f"{spec.budget}; LLM {spec.llm}; seed {spec.seed}; top-k {spec.top_k}"),
              ("Candidate budget", f"{len(outcome.archive)} trained of {outcome.candidate_budget}"),
              ("Run id", run.run_id), ("State", run.state), ("Read from", run.source),
              ("Best", f"{best.candidate_id}: S = {s_pm(best)}, S_3d = {fmt(best.s_3d)}"
                       + (" — ≈ untrained (within noise of its untrained policy)" if is_near_untrained(best) else "")
                       if best else "none yet")],
        notes=list(run.notes), footer=S_DEFINITION)
    if default_s is not None:
        report.meta.append(("Default S", f"{fmt(default_s)} ({default_source or 'given'})"))
    report.sections.append(_progress_section(outcome, default_s, zero_shot_s))
    report.sections += _design_sections(run, renderer)
    report.sections.append(_reward_section(run))
    report.sections.append(_rounds_section(outcome.rounds, outcome.best_per_round))
    report.sections.append(_candidates_section(outcome.archive))
    robustness = robustness_section(outcome.archive, outcome.rounds, spec.select.value)
    if robustness is not None:
        report.sections.append(robustness)
    report.sections.append(_reliability_section(run))
    report.sections.append(_budget_section(run))
    report.sections.append(_roles_section(run))
    report.sections.append(_degenerate_run_section(run))
    judges = _judges_section(outcome.rounds)
    if judges is not None:
        report.sections.append(judges)
    if sum(1 for r in outcome.rounds if r.judges) >= 2:
        report.sections.append(cooccurrence_section([(spec.task, outcome.rounds)], "cooccurrence"))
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
               + (", the zero-shot optimum (long dashes)" if zero_shot_s is not None else "")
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
    note = noise_note(best, "The best candidate")
    if note is not None:
        section.blocks.append(note)
    clip = _candidate_video(run, best, "best_episode", f"The best candidate's deterministic evaluation episode "
                            f"(round {best.round}, S = {s_pm(best)}).", renderer is not None)
    section.blocks.append(clip if isinstance(clip, Video) else Note(clip))
    images, why = _render_all(renderer, spec.task, [(best.params, f"{best.candidate_id} · S = {fmt(best.s, 0)}")])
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
        for r, c in winners:
            if best is not None and c.candidate_id == best.candidate_id:
                continue  # shown above
            clip = _candidate_video(run, c, f"round_{r.round}_winner_episode",
                                    f"Round {r.round}'s winner {c.candidate_id}: S = {s_pm(c)}"
                                    + (" (≈ untrained)" if is_near_untrained(c) else "") + ".", renderer is not None)
            gallery.blocks.append(clip if isinstance(clip, Video) else Note(clip))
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
        rows.append([str(r.round), str(len(r.candidates)), str(failed),
                     s_pm(winner) + (" ≈ untrained" if is_near_untrained(winner) else ""),
                     fmt(winner.s_3d if winner else None), fmt(best_per_round.get(r.round)),
                     r.winner_id or "–"])
    section = Section("Rounds", [Table(["Round", "Candidates", "Failed", "Winner S ± std", "Winner S_3d",
                                        "Best so far S", "Winner"], rows, numeric=[True] * 6,
                                       caption="Per round: candidates trained, the round winner and the best S "
                                               "found up to that round.")])
    for r in rounds:
        for note in r.notes:
            section.blocks.append(Note(f"Round {r.round}: {note}"))
    return section


def _candidates_section(archive: Sequence[CandidateRecord]) -> Section:
    ordered = sorted(archive, key=lambda c: (c.round, -c.score, c.candidate_id))
    rows = [[c.candidate_id, str(c.round), str(c.design_index), str(c.reward_index), s_pm(c),
             fmt(c.metrics.get("score_untrained")), "yes" if is_near_untrained(c) else "",
             fmt(c.s_3d), c.state.value, c.error or ""] for c in ordered]
    noisy = sum(1 for c in archive if is_near_untrained(c))
    caption = ("Every candidate of the run, by round and S. S ± std over the evaluation episodes; 'untrained S' is "
               "the same policy before training (the curve's first point); '≈ untrained' marks an S within one "
               f"standard deviation of it ({noisy} of {len(archive)}).")
    return Section("Candidates", [Table(["Candidate", "Round", "Design", "Reward", "S ± std", "Untrained S",
                                         "≈ untrained", "S_3d", "State", "Error"],
                                        rows, numeric=[False, True, True, True, True, True, False, True],
                                        caption=caption)])


def robustness_section(archive: Sequence[CandidateRecord], rounds: Sequence[RoundRecord],
                       select: str = "s", bars: int = 12) -> Section | None:
    """Robustness under domain randomisation: the figures per candidate, the Pareto front over (S, robustness,
    efficiency) in 2-D projections with its normalised 3-D hypervolume, and S under each perturbed model for
    the best `bars` candidates by S. None when no candidate has a robustness evaluation."""
    scored = [c for c in archive if c.state is CandidateState.SUCCEEDED and c.s is not None]
    evaluated = [c for c in scored if "robust_s_p10" in c.metrics]
    if not evaluated:
        return None
    front = selection.pareto_front(scored)
    on_front = {c.candidate_id for c in front}
    winners = [r.winner_id for r in rounds if r.winner_id]
    section = Section("Robustness and the Pareto front")
    section.blocks.append(Note(f"Every candidate was also scored on perturbed models of its design (friction, body "
                               f"masses, actuator gear, observation noise; docs/evaluation.md). Selection: "
                               f"{select}."))
    ordered = sorted(scored, key=lambda c: (-c.score, c.candidate_id))
    rows = []
    for c in ordered:
        s, robust, eff = selection.objectives(c)
        rows.append([c.candidate_id, str(c.round), fmt(c.s), fmt(c.metrics.get("robust_s_mean")),
                     fmt(c.metrics.get("robust_s_p10")), fmt(c.metrics.get("robustness"), 2), fmt(eff, 3),
                     "yes" if c.candidate_id in on_front else "", "yes" if c.candidate_id in winners else ""])
    section.blocks.append(Table(["Candidate", "Round", "S", "S mean (perturbed)", "S_p10", "Robustness",
                                 "Efficiency", "Pareto front", "Selected"], rows,
                                numeric=[False, True, True, True, True, True, True],
                                caption="Robustness = S_p10 / S; efficiency = metres per unit control energy."))
    points = [(c.candidate_id, selection.objectives(c)) for c in scored]
    try:
        volume = normalised_hypervolume([p for _, p in points])
    except ValueError:  # an objective that is 0 for every candidate (e.g. nobody moved): no volume to show
        volume = None
    section.blocks.append(Figure("pareto_front", fig.pareto_figure(points, sorted(on_front), winners, volume),
                                 caption="The run's candidates over (S, robustness, efficiency), three 2-D "
                                         "projections; coloured: the 3-D Pareto front; ringed: the rounds' "
                                         "selected winners.",
                                 alt="Pareto front scatter plots"))
    top = [c for c in ordered if "robust_s_p10" in c.metrics][:bars]
    series = [(c.candidate_id, float(c.s), [c.metrics[f"robust_s_{i}"] for i in range(int(c.metrics.get(
        "robust_models", 0))) if f"robust_s_{i}" in c.metrics]) for c in top]
    section.blocks.append(Figure("perturbation_bars", fig.perturbation_bars_figure(series),
                                 caption=f"S on the nominal model and under each perturbed model, the best "
                                         f"{len(top)} candidates by S.", alt="grouped bars of S per perturbation"))
    return section


def normalised_hypervolume(points: Sequence[tuple[float, float, float]]) -> float:
    """The 3-D hypervolume (analysis/hypervolume.py) of points scaled by their per-objective maxima, reference 0."""
    a = np.asarray(points, dtype=np.float64)
    tops = a.max(axis=0)
    if a.size == 0 or np.any(tops <= 0):
        raise ValueError("every objective needs a positive maximum")
    return float(hypervolume(np.clip(a / tops, 0.0, None), [0.0, 0.0, 0.0]))


def _reliability_section(run: RunData) -> Section:
    stats = run.outcome.reliability
    rates = stats.rates()
    rows = [
        ["Reward programs generated", str(stats.reward_programs)],
        ["… compiled and passed the checks at the first attempt", f"{stats.reward_first_attempt_ok} "
                                                                  f"({pct(rates['reward_first_attempt_compile_rate'])})"],
        ["… repaired after a failed first attempt", f"{stats.reward_repaired}" + (
            f" ({pct(rates['reward_repair_success_rate'])} of those that failed)"
            if rates["reward_repair_success_rate"] is not None else "")],
        ["… discarded after every repair failed", str(stats.reward_discarded)],
        ["Design proposals", str(stats.design_proposals)],
        ["… valid at the first attempt", f"{stats.design_first_attempt_ok} "
                                         f"(rejection rate {pct(rates['design_rejection_rate'])})"],
        ["… discarded (still invalid after repairs)", str(stats.design_discarded)],
        ["… refused by the physics stability screen (at some attempt)", str(stats.design_unstable)],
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


# What the engine puts in place of an answer that is still invalid after its repairs (engine/steps.py).
_REPLACED_BY = {
    "thesis": "dropped (no synthesis); none valid: the archive's best or the stock design",
    "antithesis": "no critique (the synthesis prompt says none)",
    "synthesis": "dropped; none valid: the archive's best or the stock design",
    "critique": "no critique (the reward prompt says none)",
    "reward": "dropped; none valid for a design: the stock reward",
    "judges": "no observation in the next round's digest",
}


def _roles_section(run: RunData) -> Section:
    section = Section("LLM answers per role")
    totals = summarize(run.ledger).get(run.run_id)
    if totals is None:
        section.blocks.append(Note("no LLM ledger entries were found for this run"))
        return section
    rows = [["Total" if row is totals.total else row.debate_role, str(row.requests), str(row.calls),
             str(row.valid_first), str(row.valid_after_repair), str(row.invalid_final), str(row.failed_tries),
             str(row.tokens_in), str(row.tokens_out), fmt(row.latency_per_call, 1),
             "" if row is totals.total else _REPLACED_BY.get(row.debate_role, "")]
            for row in [*totals.components, totals.total]]
    section.blocks.append(Table(
        ["Role", "Requests", "Answers", "Valid first time", "Repaired", "Replaced", "Failed tries", "Tokens in",
         "Tokens out", "s/answer", "An answer still invalid after its repairs is replaced by"], rows,
        numeric=[False] + [True] * 9 + [False],
        caption="From the gateway's ledger: requests, answered tries (first answers and repairs), requests valid at "
                "the first answer, made valid by a repair, or replaced by the engine's fallback; failed tries are "
                "timeouts, rate limits, server and connection errors; s/answer is the mean serving time of an answer."))
    return section


def _degenerate_run_section(run: RunData) -> Section:
    from services.orchestrator.analysis.degenerate import degenerate_rate

    outcome = run.outcome
    summary = degenerate_rate(outcome.archive, dropped=dropped_slots(outcome.rounds, outcome.spec.method.value,
                                                                     outcome.spec.rewards))
    rows = [["Degenerate candidate slots", f"{summary.count} of {summary.total} ({pct(summary.rate)})"],
            ["… training failed or no S", str(summary.failed)],
            [f"… S below {summary.threshold:g}", str(summary.below_threshold)],
            ["… dropped proposals (invalid design or reward after repairs)", str(summary.dropped)]]
    if summary.pending:
        rows.append(["Not trained yet (left out)", str(summary.pending)])
    return Section("Degenerate candidates", [Table(["Measure", "Value"], rows, numeric=[False, True],
                                                   caption="The paper's degenerate rate: failed design–reward "
                                                           "pairs (S < 100 or invalid) among the candidate "
                                                           "slots.")])


def cooccurrence_section(runs: Sequence[tuple[str, Sequence[RoundRecord]]], name: str,
                         title: str = "Critique–action co-occurrence") -> Section:
    """Judges' critiques of round k−1 against the parameter categories changed in round k, pooled over `runs`."""
    from services.orchestrator.analysis.critique_actions import (
        change_magnitude,
        chi_square,
        cooccurrence,
        merge_tables,
        pool_magnitudes,
    )

    section = Section(title)
    table = merge_tables([cooccurrence(rounds, task) for task, rounds in runs])
    if not table.pairs:
        section.blocks.append(Note("no (critique, next-round design) pair: co-occurrence needs judged rounds "
                                   "followed by rounds with designs"))
        return section
    cells = chi_square(table)
    criteria, categories = list(table.criteria), list(table.categories)
    observed = np.array([[table.observed[c][g] for g in categories] for c in criteria], dtype=float)
    expected = np.array([[next(x.expected for x in cells if (x.criterion, x.category) == (c, g)) or 0.0
                          for g in categories] for c in criteria])
    section.blocks.append(Figure(name, fig.cooccurrence_figure(observed, expected, criteria, categories),
                                 f"Pairs of a judge critique (typed by criterion) and a design of the next round, "
                                 f"counted by the parameter categories the design changed against the critiqued "
                                 f"winner ({table.pairs} pairs from {table.critiques} critiques and "
                                 f"{table.design_changes} designs); dashed: the count expected under "
                                 f"independence."))
    rows = [[x.criterion, x.category, str(x.observed), fmt(x.expected, 1), fmt(x.chi2, 2), _p(x.p),
             _p(x.q) + (" †" if x.significant else "")] for x in cells]
    section.blocks.append(Table(["Critique", "Parameters", "Observed", "Expected", "χ²", "p", "BH-adjusted p"],
                                rows, numeric=[False, False, True, True, True, True, True],
                                caption="χ² test of independence (2×2, 1 dof) per cell, Benjamini–Hochberg "
                                        "over the cells; † adjusted p ≤ 0.05."))
    magnitude = pool_magnitudes([change_magnitude(rounds, task) for task, rounds in runs])
    if magnitude.mean is not None:
        section.blocks.append(Text(f"Design change between consecutive round winners (mean |Δ| / range over the "
                                   f"parameters): {magnitude.mean:.3f} ± {magnitude.std:.3f} over "
                                   f"{len(magnitude.values)} transitions."))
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


# ---- experiment report ---------------------------------------------------------------------------
# Methods whose "rounds" are debate rounds or reward iterations, comparable on one x axis; BO's
# batches and RoboMoRe's coarse/fine stages are not, and zero-shot is drawn as its final level.
ROUND_METHODS = ("d2c", "single_agent", "thesis_only", "no_judges", "eureka")
CROSSOVER_ROWS = (("default", "default"), ("default", "d2c"), ("d2c", "default"), ("d2c", "d2c"))
RoundsSource = Callable[[str], Sequence[RoundRecord]] | Mapping[str, Sequence[RoundRecord]]


def _rounds_of(source: RoundsSource | None, run_id: str) -> Sequence[RoundRecord] | None:
    if source is None:
        return None
    if isinstance(source, Mapping):
        return source.get(run_id)
    try:
        return source(run_id)
    except LookupError:  # a planned search whose run does not exist yet
        return None


def experiment_report(results, *, rounds: RoundsSource | None = None,
                      renderer: Renderer | None = render_design_image) -> Report:
    """The report of one experiment (`ExperimentResults`) as a `Report` (nothing written).

    `rounds` gives each search run's stored rounds (run id → RoundRecords) for the analyses that need
    every candidate (hypervolume, degenerate rate); without it those sections say so.
    """
    spec = results.spec
    methods = [m.value for m in spec.methods]
    done = sum(1 for s in results.searches if s.state == "succeeded")
    report = Report(
        footer=S_DEFINITION,
        title=f"Experiment report — {results.experiment_id}",
        subtitle=results.name or spec.name,
        meta=[("Experiment", results.experiment_id), ("Name", spec.name), ("State", f"{results.state} "
                                                                                  f"(stage {results.stage})"),
              ("Tasks", ", ".join(spec.tasks)), ("Methods", ", ".join(methods)),
              ("Search seeds", ", ".join(str(s) for s in spec.seeds)),
              ("Per search", f"{shape(spec.rounds, spec.designs, spec.rewards)}; budget "
                             f"{spec.budget}; LLM {spec.llm}"),
              ("Final evaluation", f"{spec.repeats} retrainings per pair; cross-over "
                                   f"{'on' if spec.crossover else 'off'}"),
              ("Searches finished", f"{done} of {len(results.searches)}")])
    if results.error:
        report.notes.append(f"the experiment stopped with an error: {results.error}")
    if done < len(results.searches):
        report.notes.append("not every search has finished: numbers cover the searches stored so far")
    stored = {s.run_id: _rounds_of(rounds, s.run_id) for s in results.searches} if rounds is not None else None
    report.sections += [
        _normalised_section(results, methods),
        _rounds_progress_section(results, methods),
        _per_seed_section(results, methods),
        _tests_section(results, methods),
        _final_section(results),
        _crossover_section(results),
        _similarity_section(results, methods),
        _hypervolume_section(results, methods, stored),
        _degenerate_section(results, methods, stored),
        *_judge_analysis_sections(results, methods, stored),
        _gallery_section(results, methods, renderer),
        _searches_section(results),
    ]
    return report


def build_experiment_report(results, out_dir: str | Path, **options) -> dict[str, Path]:
    """Write the experiment report into `out_dir`; see `experiment_report` for options."""
    return write_report(experiment_report(results, **options), out_dir)


def _summary(results, task: str, method: str) -> tuple[float | None, float | None, int]:
    mean, std, n = results.normalised_summary(task, method)
    return mean, (0.0 if std is None and n == 1 else std), n


def _normalised_section(results, methods: list[str]) -> Section:
    section = Section("Default-normalised scores")
    mean, std = {}, {}
    for task in results.spec.tasks:
        for method in methods:
            m, s, n = _summary(results, task, method)
            if n:
                mean[(task, method)], std[(task, method)] = m, s
    if not mean:
        section.blocks.append(Note("no search has a Default-normalised score yet (each needs its seed's Default "
                                   "search)"))
        return section
    section.blocks.append(Figure("normalised_scores", fig.grouped_bars_figure(
        results.spec.tasks, methods, mean, std, ylabel="best S / Default S (same seed)",
        title="Default-normalised score (mean ± std over search seeds)", reference=1.0, reference_label="Default"),
        "Each search's best S divided by the best S of the Default search with the same task and seed; bars are "
        "the mean over seeds, error bars the sample standard deviation. The y scale is broken where one task "
        "dwarfs the rest."))
    return section


def normalised_curves(results, task: str, method: str) -> list[dict[int, float]]:
    """Per seed: {round: best-so-far S / Default S of the same seed}, rounds before any score left out."""
    curves = []
    for seed in results.spec.seeds:
        search, default = results.search(task, method, seed), results.search(task, "default", seed)
        if search is None or default is None:
            continue
        curve = {k: n for k, value in enumerate(search.best_per_round, start=1)
                 if (n := fig.normalise(value, default.best_s)) is not None}
        if curve:
            curves.append(curve)
    return curves


def _rounds_progress_section(results, methods: list[str]) -> Section:
    section = Section("Best-so-far over rounds")
    panels, zero_shot = [], {}
    for task in results.spec.tasks:
        bands = {m: fig.band_over_seeds(c) for m in methods if m in ROUND_METHODS
                 if (c := normalised_curves(results, task, m))}
        z, _, n = _summary(results, task, "zero_shot")
        if n:
            zero_shot[task] = z
        if bands or task in zero_shot:
            panels.append((task, bands))
    if not panels:
        section.blocks.append(Note("no round-based search (D2C, its ablations, Eureka) has normalised scores yet"))
        return section
    section.blocks.append(Figure("normalised_over_rounds", fig.normalised_rounds_figure(panels, zero_shot),
                                 "Best-so-far Default-normalised score after each round: mean over search seeds "
                                 "(line) ± std (band). Dashed: Default (1.0); long dashes: zero-shot's final score "
                                 "(its whole candidate budget without feedback), where zero-shot was run."))
    return section


def _per_seed_section(results, methods: list[str]) -> Section:
    tasks = results.spec.tasks
    rows = []
    for method in methods:
        for seed in results.spec.seeds:
            cells = []
            for task in tasks:
                s = results.search(task, method, seed)
                cells.append(fmt(s.normalised if s else None, 2))
            rows.append([fig.method_label(method), str(seed), *cells])
        summary = []
        for task in tasks:
            m, s, n = results.normalised_summary(task, method)
            summary.append("–" if m is None else f"{m:.2f} ± {s:.2f}" if s is not None else f"{m:.2f}")
        rows.append([fig.method_label(method), "mean ± std", *summary])
    return Section("Per-seed normalised scores", [Table(
        ["Method", "Seed", *[fig.task_label(t) for t in tasks]], rows, numeric=[False, False] + [True] * len(tasks),
        caption="Best S of each search / best S of the Default search with the same seed; mean ± sample std over "
                "seeds.")])


def _tests_section(results, methods: list[str]) -> Section:
    section = Section("Statistical tests")
    if "d2c" not in methods or len([m for m in methods if m not in ("d2c", "default")]) == 0:
        section.blocks.append(Note("tests compare D2C against the other methods: this experiment has nothing "
                                   "to compare"))
        return section
    rows = []
    for task in results.spec.tasks:
        for row in results.comparisons(task):
            rows.append([fig.task_label(task), f"D2C vs {fig.method_label(row['method'])}", str(row["n_a"]),
                         str(row["n_b"]), fmt(row["mean_a"], 2), fmt(row["mean_b"], 2), _p(row["p"]),
                         _p(row["p_adjusted"]) + (" †" if row["significant"] else ""), fmt(row["hedges_g"], 2)])
    section.blocks.append(Table(
        ["Task", "Comparison", "n D2C", "n other", "D2C mean", "Other mean", "Welch p", "BH-adjusted p",
         "Hedges' g"], rows, numeric=[False, False] + [True] * 7,
        caption="Two-sided Welch t-tests on the per-seed normalised scores, computed here from the per-seed "
                "table; Benjamini–Hochberg over every (task, method) pair of the experiment; † adjusted p ≤ 0.05; "
                "Hedges' g is the small-sample-corrected effect size. '–': fewer than 2 seeds on a side or no "
                "variance."))
    section.blocks.append(Text("With few seeds these tests are descriptive; read them with the per-seed values "
                               "and the effect sizes."))
    return section


def _p(value: float | None) -> str:
    if value is None:
        return "–"
    return f"{value:.2e}" if value < 1e-4 else f"{value:.4f}"


def _mean_pm(mean: float | None, std: float | None, digits: int = 0) -> str:
    if mean is None:
        return "–"
    return f"{mean:,.{digits}f}" + (f" (± {std:,.{digits}f})" if std is not None else "")


def _final_section(results) -> Section:
    section = Section("Final evaluation")
    if not results.final:
        section.blocks.append(Note("no final retraining is stored yet"))
        return section
    rows = [[fig.task_label(r.task), fig.method_label(r.method or r.morphology), str(r.search_seed),
             f"{r.finished} of {len(r.scores)}", _mean_pm(r.mean, r.std), fmt(r.normalised, 2)]
            for r in results.final]
    section.blocks.append(Table(["Task", "Method", "Search seed", "Repeats done", "S mean (± std)",
                                 "Normalised"], rows, numeric=[False, False, True, True, True, True],
                                caption="The best pair of each search retrained with fresh seeds; normalised by "
                                        "the Default pair's retraining mean of the same seed."))
    return section


def _crossover_section(results) -> Section:
    section = Section("Design–reward cross-over")
    tasks = [t for t in results.spec.tasks if any(r.task == t for r in results.crossover)]
    if not tasks:
        section.blocks.append(Note("no cross-over retraining is stored (cross-over off, or not reached yet)"))
        return section
    names = {"default": "Default", "d2c": "D2C"}
    rows = []
    for morphology, reward in CROSSOVER_ROWS:
        cells = []
        for task in tasks:
            cell = results.crossover_cell(task, morphology, reward)
            cells.append(_mean_pm(cell.mean, cell.std) if cell else "–")
        rows.append([names[morphology], names[reward], *cells])
    rows.append(["Interaction Δ_int", "", *[fmt(results.delta_int(t), 0) for t in tasks]])
    section.blocks.append(Table(["Morphology", "Reward", *[fig.task_label(t) for t in tasks]], rows,
                                numeric=[False, False] + [True] * len(tasks),
                                caption="Mean S (± sample std) over the retrainings of each condition. Δ_int = "
                                        "S(D2C, D2C) − S(D2C, Def.) − S(Def., D2C) + S(Def., Def.) from the four "
                                        "means; positive values mean morphology and reward work better together "
                                        "than their separate gains add up to."))
    return section


def reward_groups(results, task: str, methods: Sequence[str]) -> dict[str, list[str]]:
    """method → the best reward program of each of its searches on `task` (stock reward where it kept it)."""
    stock = get_task(task).stock_reward_source()
    groups: dict[str, list[str]] = {}
    for method in methods:
        sources = [s.best_reward_source or stock for s in results.searches
                   if s.task == task and s.method == method and s.best_candidate_id is not None]
        if sources:
            groups[method] = sources
    return groups


def _similarity_section(results, methods: list[str]) -> Section:
    from services.orchestrator.analysis.reward_similarity import mean_over_tasks, similarity_matrix

    section = Section("Reward-code similarity")
    per_task = {}
    for task in results.spec.tasks:
        groups = reward_groups(results, task, methods)
        if len(groups) >= 2:
            per_task[task] = similarity_matrix(groups, task=task)
    if not per_task:
        section.blocks.append(Note("reward similarity needs the best reward programs of at least two methods on a "
                                   "task"))
        return section
    labels, mean = mean_over_tasks(per_task)
    section.blocks.append(Figure("reward_similarity", fig.similarity_figure(
        [("mean over tasks" if len(per_task) > 1 else fig.task_label(next(iter(per_task))), labels, mean)]),
        "Cosine similarity of the AST feature vectors of the methods' best reward programs (one per search; "
        "methods that keep the stock reward contribute the stock program), per task then averaged over tasks. "
        "Off the diagonal: mean over pairs of programs of the two methods; on it: mean over distinct pairs of the "
        "method's own programs. Lower means more distinct reward structure."))
    if len(per_task) > 1:
        section.blocks.append(Figure("reward_similarity_per_task", fig.similarity_figure(
            [(fig.task_label(t), lab, m) for t, (lab, m) in per_task.items()]), "The same, per task."))
    return section


def _search_candidates(stored, search) -> list[CandidateRecord] | None:
    if stored is None:
        return None
    rounds = stored.get(search.run_id)
    return None if rounds is None else [c for r in rounds for c in r.candidates]


def _hypervolume_section(results, methods: list[str], stored) -> Section:
    from services.orchestrator.analysis.hypervolume import dimensions, normalisation_bounds, run_hypervolume

    section = Section("Pareto hypervolume")
    if stored is None:
        section.blocks.append(Note("hypervolume needs every candidate of every search: report from the database"))
        return section
    mean, std, rows, problems = {}, {}, [], []
    for task in results.spec.tasks:
        searches = [(s, c) for s in results.searches if s.task == task
                    if (c := _search_candidates(stored, s)) is not None]
        if not searches:
            continue
        try:
            bounds = normalisation_bounds([c for _, c in searches], task)
            values = {(s.method, s.seed): run_hypervolume(c, task, bounds) for s, c in searches}
        except ValueError as exc:  # candidates without the metrics the objectives need
            problems.append(f"{fig.task_label(task)}: {exc}")
            continue
        for method in methods:
            m, sd, n = fig.mean_std([v for (meth, _), v in values.items() if meth == method])
            if n:
                mean[(task, method)], std[(task, method)] = m, sd
                rows.append([fig.task_label(task), " × ".join(dimensions(task)), fig.method_label(method), str(n),
                             f"{m:.3f}", f"{sd:.3f}"])
    for problem in problems:
        section.blocks.append(Note(f"hypervolume not computed for {problem}"))
    if not mean:
        section.blocks.append(Note("no search has trained candidates with the objectives' metrics yet"))
        return section
    tasks = [t for t in results.spec.tasks if any(k[0] == t for k in mean)]
    section.blocks.append(Figure("hypervolume", fig.grouped_bars_figure(
        tasks, methods, mean, std, ylabel="hypervolume (normalised objectives)",
        title="Pareto hypervolume of each search's candidates (mean ± std over seeds)", allow_break=False,
        group_labels={t: f"{fig.task_label(t)} ({len(dimensions(t))}-D)" for t in tasks}),
        "Exact hypervolume of the candidates' (distance, stability, efficiency) points — 3-D where stability is "
        "informative, 2-D (distance, efficiency) otherwise — each objective scaled by its largest value over every "
        "search of the task, reference point at 0."))
    section.blocks.append(Table(["Task", "Objectives", "Method", "Seeds", "Mean", "Std"], rows,
                                numeric=[False, False, False, True, True, True]))
    return section


def dropped_slots(rounds: Sequence[RoundRecord], method: str, rewards: int) -> int:
    """Candidate slots lost to dropped proposals, with each method's rewards per design."""
    from services.orchestrator.analysis.degenerate import dropped_proposals
    from services.orchestrator.engine.methods.robomore import COARSE_REWARDS as ROBOMORE_COARSE_REWARDS

    total = 0
    for r in rounds:
        per_design = 1 if method == "bo" else ROBOMORE_COARSE_REWARDS if (method == "robomore" and r.round == 1) \
            else rewards
        total += dropped_proposals([r], per_design)
    return total


def _degenerate_section(results, methods: list[str], stored) -> Section:
    from services.orchestrator.analysis.degenerate import degenerate_rate

    section = Section("Degenerate candidates")
    if stored is None:
        section.blocks.append(Note("the degenerate rate needs every candidate of every search: report from the "
                                   "database"))
        return section
    mean, std, rows = {}, {}, []
    for task in results.spec.tasks:
        for method in methods:
            summaries = []
            for s in results.searches:
                if s.task == task and s.method == method and (rounds := stored.get(s.run_id)) is not None:
                    candidates = [c for r in rounds for c in r.candidates]
                    summaries.append(degenerate_rate(candidates, dropped=dropped_slots(rounds, method,
                                                                                        results.spec.rewards)))
            rates = [x.rate for x in summaries if x.rate is not None]
            if not rates:
                continue
            m, sd, _ = fig.mean_std([100 * r for r in rates])
            mean[(task, method)], std[(task, method)] = m, sd
            count, total = sum(x.count for x in summaries), sum(x.total for x in summaries)
            rows.append([fig.task_label(task), fig.method_label(method), f"{count} of {total}",
                         f"{m:.1f} ± {sd:.1f} %", str(sum(x.failed for x in summaries)),
                         str(sum(x.below_threshold for x in summaries)), str(sum(x.dropped for x in summaries))])
    if not mean:
        section.blocks.append(Note("no search has trained candidates yet"))
        return section
    section.blocks.append(Figure("degenerate_rate", fig.grouped_bars_figure(
        results.spec.tasks, methods, mean, std, ylabel="degenerate candidates (%)",
        title="Degenerate-candidate rate (mean ± std over seeds)", allow_break=False),
        "Share of a search's candidate slots that produced a failed pair: training failed, S < 100, or the "
        "proposal was dropped (invalid design or reward program after repairs)."))
    section.blocks.append(Table(["Task", "Method", "Degenerate (pooled)", "Rate per search", "Failed", "S < 100",
                                 "Dropped"], rows, numeric=[False, False, True, True, True, True, True]))
    return section


def _judge_analysis_sections(results, methods: list[str], stored) -> list[Section]:
    """Co-occurrence pooled over the D2C searches (as the paper pools its D2C runs), and the design-change
    magnitudes of D2C against no-judges searches where both were run."""
    from services.orchestrator.analysis.critique_actions import (
        change_magnitude,
        compare_change_magnitudes,
        pool_magnitudes,
    )

    if stored is None or "d2c" not in methods:
        return []
    runs = {m: [(s.task, stored[s.run_id]) for s in results.searches if s.method == m and stored.get(s.run_id)]
            for m in ("d2c", "no_judges")}
    if not runs["d2c"]:
        return []
    section = cooccurrence_section(runs["d2c"], "cooccurrence", "Critique–action co-occurrence (D2C searches)")
    if runs["no_judges"]:
        a = pool_magnitudes([change_magnitude(r, t) for t, r in runs["d2c"]])
        b = pool_magnitudes([change_magnitude(r, t) for t, r in runs["no_judges"]])
        test = compare_change_magnitudes(a.values, b.values)
        section.blocks.append(Table(
            ["Searches", "Transitions", "Change (mean ± std)", "Mann–Whitney p"],
            [["D2C (judges)", str(len(a.values)), _mean_pm(a.mean, a.std, 3), _p(test.p)],
             ["no judges", str(len(b.values)), _mean_pm(b.mean, b.std, 3), ""]], numeric=[False, True, True, True],
            caption="Normalised design change between consecutive round winners (mean |Δ| / range over the "
                    "parameters, population std), pooled over searches; two-sided Mann–Whitney U test."))
    return [section]


def _gallery_section(results, methods: list[str], renderer: Renderer | None) -> Section:
    section = Section("Best designs")
    cells = []
    for task in results.spec.tasks:
        for method in methods:
            found = [s for s in results.searches if s.task == task and s.method == method and s.best_params
                     and s.best_s is not None]
            best = max(found, key=lambda s: s.best_s, default=None)
            cells.append((task, method, best))
    if not any(best for *_, best in cells):
        section.blocks.append(Note("no search has a best design yet"))
        return section
    if renderer is None:
        section.blocks.append(Note("designs were not rendered (rendering switched off)"))
        return section
    images = []
    try:
        for task, method, best in cells:
            caption = f"{fig.task_label(task)} · {fig.method_label(method)}"
            if best is None:
                images.append((None, caption + "\n(no result)"))
            else:
                images.append((renderer(task, best.best_params),
                               f"{caption}\nS = {fmt(best.best_s, 0)} (seed {best.seed})"))
    except Exception as exc:  # no GL backend: leave the gallery out, keep the report
        section.blocks.append(Note(f"designs could not be rendered: {exc}"))
        return section
    section.blocks.append(Figure("best_designs", fig.gallery_figure(images, columns=len(methods)),
                                 "The best design of each task (rows) and method (columns) over its search seeds, "
                                 "at its initial pose.", alt="gallery of the best designs"))
    return section


def _searches_section(results) -> Section:
    rows = [[fig.task_label(s.task), fig.method_label(s.method), str(s.seed), s.run_id, s.state, fmt(s.best_s),
             fmt(s.best_s_3d), fmt(s.normalised, 2), str(s.candidates), str(s.candidates_failed)]
            for s in results.searches]
    return Section("Searches", [Table(["Task", "Method", "Seed", "Run", "State", "Best S", "Best S_3d",
                                       "Normalised", "Candidates", "Failed"], rows,
                                      numeric=[False, False, True, False, False, True, True, True, True, True])])
