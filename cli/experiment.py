"""`d2c experiment`: the paper's two-stage protocol (searches, final evaluation, cross-over) from a spec file.

    d2c experiment run SPEC_FILE [--db URL|PATH] [--out DIR] [--id ID] [--resume ID] [--trainer local|batched]
    d2c experiment show ID [--db ...] [--json]
    d2c experiment list [--db ...] [--json]

Results land in the run database (default OUT/d2c.sqlite, the layout `d2c serve --data-dir OUT` reads),
so the searches also show up in the API and the dashboard. D2C_TRAINER_FACTORY=module:callable
replaces the trainer, as for `d2c serve`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from cli.args import print_json
from cli.main import UsageError
from shared.wording import count

DEFAULT_OUT = "d2c-data"


def register(subparsers) -> None:
    p = subparsers.add_parser("experiment", help="run and inspect experiments (searches over seeds, final "
                                                 "evaluation, cross-over)")
    sub = p.add_subparsers(dest="experiment_command", required=True, parser_class=type(p))

    def storage_flags(q) -> None:
        q.add_argument("--out", default=DEFAULT_OUT, help=f"data folder: artifacts, LLM cache, default database "
                                                          f"(default ./{DEFAULT_OUT}, as d2c serve)")
        q.add_argument("--db", metavar="URL|PATH", help="the run database: a SQLite path, sqlite:///PATH or "
                                                       "postgresql+psycopg://USER@HOST/DB (default OUT/d2c.sqlite)")

    r = sub.add_parser("run", help="run an experiment spec (TOML or YAML), or continue a stored experiment")
    r.add_argument("spec_file", nargs="?", metavar="SPEC_FILE", help="the spec (optional with --resume: the stored "
                                                                     "spec is used)")
    storage_flags(r)
    r.add_argument("--id", help="the experiment id (default exp-<time>-<hex>); an existing id continues that "
                                "experiment")
    r.add_argument("--resume", metavar="ID", help="continue a stored experiment; skips finished searches and "
                                                  "retrainings")
    r.add_argument("--trainer", choices=["local", "batched"], help="override the spec's trainer")
    r.add_argument("--no-dry-run", action="store_true", help="check reward programs statically only")
    r.set_defaults(handler=run)

    s = sub.add_parser("show", help="an experiment's tables: normalised scores, cross-over with Δ_int, tests")
    s.add_argument("experiment_id", metavar="ID")
    storage_flags(s)
    s.add_argument("--json", action="store_true")
    s.set_defaults(handler=show)

    ls = sub.add_parser("list", help="stored experiments")
    storage_flags(ls)
    ls.add_argument("--json", action="store_true")
    ls.set_defaults(handler=list_)


def _database(args):
    from services.orchestrator.storage.database import Database, DatabaseURLError

    url = args.db or str((Path(args.out) / "d2c.sqlite").resolve())
    try:
        db = Database(url)
    except DatabaseURLError as exc:
        raise UsageError(f"--db: {exc}") from None
    try:
        db.upgrade()
    except Exception as exc:
        raise UsageError(f"--db {db.safe_url}: cannot open the database: {type(exc).__name__}: {exc}") from None
    return db


def _spec_and_id(args, db):
    from services.orchestrator.experiments.spec import (
        SpecError,
        check_experiment_id,
        implied_notes,
        new_experiment_id,
        parse_spec,
        read_spec_file,
    )
    from services.orchestrator.experiments.store import ExperimentStore

    if args.resume and args.id:
        raise UsageError("give --id (start or continue that id) or --resume ID, not both")
    spec = None
    if args.spec_file:
        try:
            raw = read_spec_file(args.spec_file)
            spec = parse_spec(raw, args.spec_file)
        except SpecError as exc:
            raise UsageError(str(exc)) from None
        for note in implied_notes(raw):
            print(f"d2c experiment: {args.spec_file}: {note}", file=sys.stderr)
    if args.resume:
        stored = ExperimentStore(db).spec(args.resume)
        if stored is None:
            raise UsageError(f"--resume {args.resume!r}: no such experiment in {db.safe_url}; stored experiments: "
                             f"{', '.join(ExperimentStore(db).ids()) or 'none'}")
        return spec or stored, args.resume
    if spec is None:
        raise UsageError("give a SPEC_FILE (or --resume ID to continue a stored experiment)")
    experiment_id = args.id or new_experiment_id()
    try:
        check_experiment_id(experiment_id)
    except ValueError as exc:
        raise UsageError(f"--id: {exc}") from None
    return spec, experiment_id


def _missing_resume_database(args) -> None:
    """`--resume` needs the database the experiment is in: refuse before any folder or file is created."""
    url = args.db or str((Path(args.out) / "d2c.sqlite").resolve())
    path = url.removeprefix("sqlite:///") if url.startswith("sqlite:///") else (None if "://" in url else url)
    if args.resume and path is not None and not Path(path).expanduser().is_file():
        raise UsageError(f"--resume {args.resume!r}: there is no run database at {path} (give the --out or --db "
                         "of the experiment)")


def run(args) -> int:
    _missing_resume_database(args)
    out = Path(args.out)
    created_out = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    sqlite_file = None if args.db else out / "d2c.sqlite"
    created_db = sqlite_file is not None and not sqlite_file.exists()
    db = _database(args)
    try:
        try:
            spec, experiment_id = _spec_and_id(args, db)
        except UsageError:  # refused before anything was stored: leave no empty database (or folder) behind
            if created_db:
                db.dispose()
                sqlite_file.unlink(missing_ok=True)
                if created_out and not any(out.iterdir()):
                    out.rmdir()
            raise
        if args.trainer:
            spec = spec.model_copy(update={"trainer": args.trainer})
        return _execute(args, db, spec, experiment_id, out)
    finally:
        db.dispose()


def _execute(args, db, spec, experiment_id: str, out: Path) -> int:
    from pydantic import ValidationError

    from services.orchestrator.experiments.runner import ExperimentRunner, ExperimentStopped, SearchFailed
    from services.orchestrator.experiments.store import ExperimentBusy, SpecMismatch
    from services.orchestrator.settings import OrchestratorSettings
    from services.orchestrator.wiring import open_parts

    try:  # D2C_TRAINER_FACTORY / D2C_WORKERS apply as for `d2c serve`
        settings = OrchestratorSettings(data_dir=out, database_url=db.url.render_as_string(hide_password=False),
                                        trainer=spec.trainer, reward_dry_run=not args.no_dry_run)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise UsageError(f"D2C_{str(first['loc'][0]).upper()}: {first['msg']}") from None
    try:
        parts = open_parts(settings, model=spec.llm)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    trainer_name = parts.trainer.mode if not settings.trainer_factory else f"custom ({settings.trainer_factory})"
    started = time.perf_counter()

    def say(text: str) -> None:
        print(f"[{time.perf_counter() - started:6.0f}s] {text}", file=sys.stderr, flush=True)

    def progress(event: str, data: dict) -> None:
        if event == "search":
            say(f"search {data['run_id']}")
        elif event == "search_skipped":
            say(f"search {data['run_id']}: stored, skipped")
        elif event == "search_done":
            best = data["best_s"]
            say(f"search {data['run_id']}: best S = {'none' if best is None else f'{best:.1f}'}")
        elif event == "training":
            say(f"  {data['run_id']} round {data['round']}: training {count(data['candidates'], 'candidate')}")
        elif event == "retraining":
            say(f"retraining: {data['pending']} of {data['rows']} rows to train")
        elif event == "retraining_batch":
            say(f"  {data['task']}: {data['jobs']} jobs")
        elif event == "retrained":
            result = f"S = {data['s']:.1f}" if data["s"] is not None else f"failed ({data['error']})"
            say(f"  {data['candidate_id']}: {result}")

    runner = ExperimentRunner(parts, progress=progress)
    methods = ", ".join(m.value for m in spec.methods)
    print(f"experiment {experiment_id}: {spec.name!r}: {', '.join(spec.tasks)} x {methods} x seeds {spec.seeds}; "
          f"{spec.rounds} x {spec.designs} x {spec.rewards}, budget {spec.budget}, R = {spec.repeats}, cross-over "
          f"{'on' if spec.crossover else 'off'}, trainer {trainer_name}; database {db.safe_url}", file=sys.stderr,
          flush=True)
    try:
        results = runner.run(spec, experiment_id)
    except (SpecMismatch, ExperimentBusy) as exc:
        raise UsageError(str(exc)) from None
    except (ExperimentStopped, SearchFailed, Exception) as exc:
        reason = str(exc) if isinstance(exc, ExperimentStopped | SearchFailed) else f"{type(exc).__name__}: {exc}"
        print(f"d2c experiment: experiment {experiment_id} stopped: {reason}; everything finished is stored, rerun "
              f"with --resume {experiment_id} to continue", file=sys.stderr)
        return 1
    finally:
        parts.close()
    print(render(results))
    print(f"experiment id: {experiment_id} ({time.perf_counter() - started:.0f} s)")
    return 0


def show(args) -> int:
    from services.orchestrator.experiments.results import ExperimentNotFound, load_experiment

    db = _database(args)
    try:
        try:
            results = load_experiment(db, args.experiment_id)
        except ExperimentNotFound as exc:
            raise UsageError(str(exc)) from None
    finally:
        db.dispose()
    if args.json:
        print_json(as_json(results))
    else:
        print(render(results))
    return 0


def list_(args) -> int:
    from services.orchestrator.experiments.results import list_experiments

    db = _database(args)
    try:
        rows = list_experiments(db)
    finally:
        db.dispose()
    if args.json:
        print_json(rows)
        return 0
    if not rows:
        print("no experiments")
        return 0
    table = [["id", "name", "state", "stage", "tasks", "methods", "seeds", "searches", "retrainings", "created"]]
    for r in rows:
        table.append([r["id"], r["name"], r["state"], r["stage"], ",".join(r["tasks"]), ",".join(r["methods"]),
                      ",".join(map(str, r["seeds"])), f"{r['searches_done']}/{r['searches_total']}",
                      f"{r['trainings_done']}/{r['trainings_total']}", r["created_at"][:19]])
    print(_table(table))
    return 0


# ---- presentation ------------------------------------------------------------------------------------
def as_json(results) -> dict:
    tasks = results.spec.tasks
    methods = [m.value for m in results.spec.methods]
    normalised = {}
    for t in tasks:
        normalised[t] = {}
        for m in methods:
            mean, std, n = results.normalised_summary(t, m)
            normalised[t][m] = {"scores": results.normalised_scores(t, m), "mean": mean, "std": std, "n": n}
    comparisons = [row for t in tasks for row in results.comparisons(t)] if "d2c" in methods else []
    return {"results": results.model_dump(mode="json"), "normalised": normalised,
            "delta_int": {t: results.delta_int(t) for t in tasks}, "comparisons": comparisons}


def _f(x: float | None, digits: int = 0) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _pm(mean: float | None, std: float | None, digits: int = 0) -> str:
    if mean is None:
        return "-"
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if std is not None else "")


def _p(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}" if x >= 1e-4 else f"{x:.1e}"


def _table(rows: list[list[str]]) -> str:
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def render(results) -> str:
    spec = results.spec
    methods = [m.value for m in spec.methods]
    parts = [f"experiment {results.experiment_id} ({results.name}): {results.state}, stage {results.stage}"
             + (f"; error: {results.error}" if results.error else "")]

    rows = [["task", "method", *[f"seed {s}" for s in spec.seeds], "normalised mean ± std"]]
    for t in spec.tasks:
        for m in methods:
            cells = []
            for seed in spec.seeds:
                s = results.search(t, m, seed)
                if s is None or s.best_s is None:
                    cells.append(s.state if s is not None and s.state != "succeeded" else "-")
                else:
                    cells.append(f"{s.best_s:.0f} ({_f(s.normalised, 2)}x)")
            mean, std, _ = results.normalised_summary(t, m)
            rows.append([t, m, *cells, _pm(mean, std, 2)])
    parts += ["", "Search phase: best S of each seed (Default-normalised: / Default's best S of the same seed)",
              _table(rows)]

    if results.final:
        rows = [["task", "method", "search seed", "S mean ± std", "finished", "normalised"]]
        for r in results.final:
            rows.append([r.task, r.method or "-", str(r.search_seed), _pm(r.mean, r.std),
                         f"{r.finished}/{len(r.seeds)}", f"{_f(r.normalised, 2)}x" if r.normalised is not None else "-"])
        parts += ["", f"Final evaluation: the best pair of each search retrained {spec.repeats} times (fresh seeds)",
                  _table(rows)]

    if results.crossover:
        rows = [["task", "morphology", "reward", "S mean ± std", "finished"]]
        for r in results.crossover:
            rows.append([r.task, r.morphology, r.reward, _pm(r.mean, r.std), f"{r.finished}/{len(r.seeds)}"])
        parts += ["", f"Cross-over: {{Default, D2C}} morphology x {{Default, D2C}} reward, {spec.repeats} retrainings "
                      "each (D2C = the best D2C pair over the search seeds)", _table(rows)]
        parts.append("  ".join(f"Δ_int({t}) = {_f(results.delta_int(t), 0)}" for t in spec.tasks))

    if "d2c" in methods:
        tests = [row for t in spec.tasks for row in results.comparisons(t)]
        if tests:
            rows = [["task", "method", "d2c", "method mean", "p", "p (BH)", "Hedges' g", "n"]]
            for c in tests:
                rows.append([c["task"], c["method"], _f(c["mean_a"], 2), _f(c["mean_b"], 2), _p(c["p"]),
                             _p(c["p_adjusted"]) + (" *" if c["significant"] else ""), _f(c["hedges_g"], 2),
                             f"{c['n_a']}/{c['n_b']}"])
            parts += ["", f"Tests: d2c vs each method on the normalised per-seed scores (two-sided Welch, Hedges' g; "
                          f"Benjamini-Hochberg over {len(tests)} tests, * = significant at 0.05)", _table(rows)]
    return "\n".join(parts)
