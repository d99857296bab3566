"""Run and experiment reports: what goes into each figure and table, self-containment, and `d2c report`."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from report_fakes import UNSAFE_REWARD, experiment_results, search_rounds, tiny_image, write_png_check

from cli.main import main
from services.llm_gateway.ledger import summarize
from services.orchestrator.reports import figures as f
from services.orchestrator.reports.document import Figure, Table, render_html
from services.orchestrator.reports.report import (
    build_experiment_report,
    build_run_report,
    candidate_points,
    experiment_report,
    normalised_curves,
    reward_groups,
    run_report,
)
from services.orchestrator.reports.run_data import load_run_from
from shared.tasks import get_task


def _section(report, title):
    return next(s for s in report.sections if s.title == title)


def _blocks(section, kind):
    return [b for b in section.blocks if isinstance(b, kind)]


def _links_exist(out: Path) -> None:
    md = (out / "report.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert links, "the markdown links its figures"
    for link in links:
        assert write_png_check(out / link)[0] > 0


@pytest.fixture(scope="module")
def d2c_run(step_store_runs):
    return load_run_from(step_store_runs.path, "run-d2c")


def test_run_report_sections_and_the_data_behind_its_figures_and_tables(d2c_run):
    report = run_report(d2c_run, renderer=tiny_image)
    outcome = d2c_run.outcome
    titles = [s.title for s in report.sections]
    assert titles == ["Best-so-far S over rounds", "Best design", "Round winners", "Best reward program", "Rounds",
                      "Candidates", "Robustness and the Pareto front", "Reliability", "LLM budget", "LLM answers per role", "Degenerate candidates",
                      "Judges' critiques",
                      "Critique–action co-occurrence"]
    # The figure's dots are every candidate; its line is the archive's best-so-far, which the helper reproduces.
    scored, failed = candidate_points(outcome.archive)
    assert len(scored) == len(outcome.archive) == 6 and failed == []
    assert f.best_so_far(scored) == sorted(outcome.best_per_round.items())
    # Round winners: one rendered cell per round, three columns.
    (gallery,) = _blocks(_section(report, "Round winners"), Figure)
    assert gallery.size == f.size_px("gallery_cell", rows=1, columns=3)
    # Per-round table: each round's winner and the best so far.
    (rounds,) = _blocks(_section(report, "Rounds"), Table)
    for row, r in zip(rounds.rows, outcome.rounds, strict=True):
        winner = next(c for c in r.candidates if c.candidate_id == r.winner_id)
        assert row[0] == str(r.round) and row[3] == f"{winner.s:,.1f}" and row[-1] == r.winner_id
        assert row[5] == f"{outcome.best_per_round[r.round]:,.1f}"
    # The best reward program, verbatim.
    code = _section(report, "Best reward program").blocks[0]
    assert code.text == outcome.best.reward_source
    # Budget: the ledger's totals, per component.
    (budget,) = _blocks(_section(report, "LLM budget"), Table)
    total = summarize(d2c_run.ledger)["run-d2c"].total
    assert budget.rows[-1][0] == "Total" and budget.rows[-1][5] == str(total.calls)
    assert budget.rows[-1][1] == f"{total.calls / 3:,.1f}"
    # Per role: thesis, antithesis, synthesis, critique, reward, judges; the offline agents answer validly.
    (roles,) = _blocks(_section(report, "LLM answers per role"), Table)
    assert [row[0] for row in roles.rows] == ["thesis", "antithesis", "critique", "synthesis", "reward", "judges",
                                              "Total"]
    assert roles.rows[-1][1:6] == [str(total.requests), str(total.calls), str(total.valid_first),
                                   str(total.valid_after_repair), str(total.invalid_final)]
    assert roles.rows[4][10].startswith("dropped; none valid for a design: the stock reward")
    # Judges: four personas a round; co-occurrence over the judged rounds.
    assert sum(len(b.items) for b in _section(report, "Judges' critiques").blocks if hasattr(b, "items")) == 12
    assert _blocks(_section(report, "Critique–action co-occurrence"), Figure)


def test_run_report_writes_a_self_contained_page_and_markdown_with_existing_links(d2c_run, tmp_path):
    paths = build_run_report(d2c_run, tmp_path / "r", renderer=tiny_image)
    html = paths["html"].read_text()
    # best-so-far, best design, round winners, co-occurrence, and the robustness section's two
    assert html.count('src="data:image/png;base64,') == len([k for k in paths if k.startswith("figure:")]) == 6
    assert not re.search(r'(src|href)="(https?:)?//', html)
    _links_exist(tmp_path / "r")


def test_the_default_line_comes_from_a_baseline_score_and_is_reported_as_a_ratio(d2c_run, step_store_runs):
    default = step_store_runs.outcomes["run-default"].best.s
    report = run_report(d2c_run, default_s=default, default_source="run run-default", renderer=None)
    assert ("Default S", f"{default:,.1f} (run run-default)") in report.meta
    ratio = d2c_run.outcome.best.s / default
    assert any(getattr(b, "text", "") == f"Best S is {ratio:.2f}× the Default score."
               for b in _section(report, "Best-so-far S over rounds").blocks)
    # A Default run is its own Default line.
    own = run_report(load_run_from(step_store_runs.path, "run-default"), renderer=None)
    assert ("Default S", f"{default:,.1f} (this run (method default))") in own.meta


def test_an_unsafe_reward_program_is_shown_escaped(d2c_run):
    best = d2c_run.outcome.best.model_copy(update={"reward_source": UNSAFE_REWARD})
    run = type(d2c_run)(**{**d2c_run.__dict__, "outcome": d2c_run.outcome.model_copy(update={"best": best})})
    html = render_html(run_report(run, renderer=None))
    assert "<script" not in html.lower()
    assert "&#34;&#34;&#34;&lt;/script&gt;&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt;" in html


def test_without_rendering_the_report_says_why_the_pictures_are_missing(d2c_run):
    def broken(task, params):
        raise RuntimeError("no GL here")

    report = run_report(d2c_run, renderer=broken)
    notes = [b.text for b in _section(report, "Best design").blocks if b.kind == "note"]
    # The fake run's candidates have no artifact folder: no video either, and the report says so.
    assert notes == ["no video of run-d2c-r3-d0-w0: its artifact folder is not on this machine",
                     "designs could not be rendered: no GL here"]
    assert not [fig for fig in report.figures() if fig.name in ("best_design", "round_winners")]


def test_a_partial_run_is_reported_with_its_state_and_what_is_missing(step_store_runs):
    report = run_report(load_run_from(step_store_runs.path, "run-partial"), renderer=None)
    assert ("State", "failed") in report.meta  # the run database records how it ended
    assert report.notes == ["the run is not complete: 1 of 3 rounds replayed from stored steps"]
    notes = [b.text for b in _section(report, "Rounds").blocks if b.kind == "note"]
    assert notes and notes[0].startswith("Round 2: incomplete")


# ---- experiments -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper_results():
    return experiment_results()


def test_experiment_report_tables_reproduce_the_papers_arithmetic(paper_results):
    report = experiment_report(paper_results, rounds=search_rounds(paper_results), renderer=None)
    (per_seed,) = _blocks(_section(report, "Per-seed normalised scores"), Table)
    d2c_mean = next(r for r in per_seed.rows if r[:2] == ["D2C", "mean ± std"])
    assert d2c_mean[2:] == ["3.18 ± 0.21", "9.35 ± 0.11"]  # as printed in the paper's per-seed table
    (tests,) = _blocks(_section(report, "Statistical tests"), Table)
    ant_eureka = next(r for r in tests.rows if r[:2] == ["Ant", "D2C vs Eureka"])
    # From the per-seed values (the paper's printed 0.0014 / 6.12 do not follow from them; docs/deviations.md).
    assert ant_eureka[6] == "0.0026" and ant_eureka[8] == "11.83"
    (cross,) = _blocks(_section(report, "Design–reward cross-over"), Table)
    assert cross.rows[0][:3] == ["Default", "Default", "14,886 (± 459)"]
    assert cross.rows[-1] == ["Interaction Δ_int", "", "1,795", "-718"]  # the paper's Ant and Swimmer values
    assert [fig.name for fig in report.figures()] == [
        "normalised_scores", "normalised_over_rounds", "reward_similarity", "reward_similarity_per_task",
        "hypervolume", "degenerate_rate"]
    (degenerate,) = _blocks(_section(report, "Degenerate candidates"), Table)
    bo = next(r for r in degenerate.rows if r[:2] == ["Ant", "BO"])
    assert bo[2] == "6 of 24" and bo[5] == "6"  # one of four candidates per round below S = 100


def test_experiment_figure_data_normalised_curves_and_reward_groups(paper_results):
    curves = normalised_curves(paper_results, "ant", "d2c")
    assert [round(c[5], 2) for c in curves] == [3.08, 3.42, 3.03]  # the last round is the search's best
    assert [c[1] for c in curves] == [1.0, 1.0, 1.0]  # round 1 starts at the Default level
    band = f.band_over_seeds(curves)
    assert round(band.mean[-1], 2) == 3.18 and round(band.std[-1], 2) == 0.21
    groups = reward_groups(paper_results, "ant", ["d2c", "bo", "default"])
    stock = get_task("ant").stock_reward_source()
    assert groups["bo"] == [stock] * 3 and groups["default"] == [stock] * 3 and stock not in groups["d2c"]


def test_experiment_report_is_self_contained_and_its_gallery_has_a_cell_per_task_and_method(paper_results, tmp_path):
    paths = build_experiment_report(paper_results, tmp_path / "e", rounds=search_rounds(paper_results),
                                    renderer=tiny_image)
    gallery = write_png_check(paths["figure:best_designs"])
    assert gallery == f.size_px("gallery_cell", rows=2, columns=5)
    html = paths["html"].read_text()
    assert not re.search(r'(src|href)="(https?:)?//', html) and "<script" not in html.lower()
    _links_exist(tmp_path / "e")


def test_without_stored_rounds_the_candidate_analyses_say_what_they_need(paper_results):
    report = experiment_report(paper_results, renderer=None)
    for title in ("Pareto hypervolume", "Degenerate candidates"):
        assert _section(report, title).blocks[0].text.endswith("report from the database")


# ---- the command line --------------------------------------------------------------------------------
def test_d2c_report_run_with_a_baseline_prints_the_paths(step_store_runs, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["report", "--run", "run-d2c", "--db", str(step_store_runs.path), "--baseline-run", "run-default",
                 "--no-render", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"html: {out / 'report.html'}" in printed and f"markdown: {out / 'report.md'}" in printed
    assert "Default S" in (out / "report.md").read_text()
    _links_exist(out)


def test_d2c_report_refuses_unknown_runs_and_wrong_baselines(step_store_runs, tmp_path, capsys):
    db = str(step_store_runs.path)
    assert main(["report", "--run", "run-nope", "--db", db, "-o", str(tmp_path)]) == 1
    assert "no run 'run-nope'" in capsys.readouterr().err
    assert main(["report", "--run", "run-d2c", "--db", db, "--baseline-run", "run-partial", "-o", str(tmp_path)]) == 1
    assert "--baseline-run 'run-partial' is a 'd2c' run; it must be a 'default' run" in capsys.readouterr().err
    assert main(["report", "--experiment", "exp1", "--db", db, "-o", str(tmp_path)]) == 1
    assert "no experiment with id 'exp1'; stored experiments: none" in capsys.readouterr().err
    assert main(["report", "--run", "x", "--db", str(tmp_path / "none.sqlite"), "-o", str(tmp_path)]) == 1
    assert "no such file" in capsys.readouterr().err


def test_d2c_report_on_a_service_run(service_runs, tmp_path):
    (run_id,) = service_runs.outcomes
    assert main(["report", "--run", run_id, "--db", service_runs.url, "--no-render", "-o", str(tmp_path)]) == 0
    md = (tmp_path / "report.md").read_text()
    assert f"Run report — {run_id}" in md and "| **State** | succeeded |" in md


def test_d2c_report_on_a_stored_experiment(stored_experiment, tmp_path, capsys):
    assert main(["report", "--experiment", "exp-report", "--db", stored_experiment.url, "--no-render",
                 "-o", str(tmp_path)]) == 0
    md = (tmp_path / "report.md").read_text()
    for name in ("normalised_scores", "normalised_over_rounds", "hypervolume", "degenerate_rate"):
        assert f"(figures/{name}.png)" in md
    assert "| Interaction Δ\\_int |" in md
    assert "| **Searches finished** | 4 of 4 |" in md
    assert main(["report", "--experiment", "exp-nope", "--db", stored_experiment.url, "-o", str(tmp_path)]) == 1
    assert "no experiment with id 'exp-nope'; stored experiments: exp-report" in capsys.readouterr().err


def test_the_run_report_shows_robustness_the_pareto_front_and_perturbation_bars(d2c_run, tmp_path):
    from services.orchestrator.engine import selection

    report = run_report(d2c_run, renderer=tiny_image)
    section = _section(report, "Robustness and the Pareto front")
    figures = {b.name: b for b in _blocks(section, Figure)}
    assert set(figures) == {"pareto_front", "perturbation_bars"}
    assert write_png_check_bytes(figures["pareto_front"].png) == f.size_px("panel_row")
    (table,) = _blocks(section, Table)
    scored = [c for c in d2c_run.outcome.archive if c.s is not None]
    front = {c.candidate_id for c in selection.pareto_front(scored)}
    assert front and len(table.rows) == len(scored)
    for row in table.rows:
        c = next(c for c in scored if c.candidate_id == row[0])
        assert row[4] == f"{c.metrics['robust_s_p10']:,.1f}" and row[5] == f"{c.metrics['robustness']:,.2f}"
        assert (row[7] == "yes") == (c.candidate_id in front)
    out = build_run_report(d2c_run, tmp_path / "report", renderer=tiny_image)
    md = out["markdown"].read_text()
    assert "figures/pareto_front.png" in md and "figures/perturbation_bars.png" in md
    _links_exist(tmp_path / "report")


def write_png_check_bytes(png: bytes) -> tuple[int, int]:
    import io

    from PIL import Image

    with Image.open(io.BytesIO(png)) as image:
        return image.size
