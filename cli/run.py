"""`d2c run`: one co-design search, carried out in this process, stored in the run database.

The run is an ordinary run of the same database the service uses (OUT/d2c.sqlite by default, or
`--db` a SQLite path or a PostgreSQL URL): `d2c serve --data-dir OUT` shows it in the dashboard and
`d2c report` reads it. Its folder also gets archive.json, transcript.md and best/.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from cli.main import UsageError
from shared.physics import PHYSICS_HELP


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="run a co-design search (D2C, an ablation or a baseline)")
    p.add_argument("--task", required=True)
    p.add_argument("--method", default="d2c", help="d2c, zero_shot, single_agent, thesis_only, no_judges, eureka, "
                                                   "bo, robomore or default")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--designs", type=int, default=4, help="N_m, synthesis designs per round")
    p.add_argument("--rewards", type=int, default=4, help="N_r, reward programs per design")
    p.add_argument("--budget", default="paper", help="smoke or paper")
    p.add_argument("--llm", default="offline", help="litellm model string, or offline")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--physics", default="reference", help=PHYSICS_HELP)
    p.add_argument("--out", required=True, help="output folder (artifacts, LLM cache, the default database)")
    p.add_argument("--db", help="the run database: a SQLite path, sqlite:///PATH or postgresql+psycopg://USER@HOST/DB "
                                "(default OUT/d2c.sqlite)")
    p.add_argument("--resume", metavar="RUN_ID", help="continue a stored run")
    p.add_argument("--trainer", choices=["batched", "local"], default="batched",
                   help="batched (default): a round's same-task candidates (PPO or SAC) train in one compiled "
                        "program; local: one brax training per candidate (the reference path)")
    p.add_argument("--report", metavar="DIR", help="when the run has finished, write its report (`d2c report`: HTML with "
                                                  "the rendered designs, learning curves and the archive) to DIR")
    p.add_argument("--no-dry-run", action="store_true",
                   help="check reward programs statically only (faster; the trainer still refuses broken code)")
    p.set_defaults(handler=run)


def database_url(db: str | None, out: Path) -> str:
    """The run database of a command with an output folder: `--db`, else OUT/d2c.sqlite."""
    if db is None:
        return f"sqlite:///{(out / 'd2c.sqlite').resolve()}"
    return db if "://" in db else f"sqlite:///{Path(db).expanduser().resolve()}"


def spec_from_args(args):
    from pydantic import ValidationError

    from services.orchestrator.engine.spec import RunSpec

    try:
        return RunSpec(task=args.task, method=args.method, rounds=args.rounds, designs=args.designs,
                       rewards=args.rewards, budget=args.budget, llm=args.llm, seed=args.seed,
                       physics=args.physics)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise UsageError(f"--{first['loc'][0]}: {first['msg']}") from None


def run(args) -> int:
    spec = spec_from_args(args)
    out = Path(args.out)

    from services.orchestrator.engine.engine import RunOutcome
    from services.orchestrator.run_outputs import archive_table, write_outputs
    from services.orchestrator.settings import OrchestratorSettings
    from services.orchestrator.storage.database import DatabaseURLError
    from services.orchestrator.storage.runs import RunNotFound, new_run_id
    from services.orchestrator.wiring import RunBusy, open_parts, run_in_foreground

    url = database_url(args.db, out)
    sqlite_file = Path(url.removeprefix("sqlite:///")) if url.startswith("sqlite:///") else None
    if args.resume and sqlite_file is not None and not sqlite_file.is_file():
        raise UsageError(f"--resume {args.resume!r}: there is no run database at {sqlite_file} (give the --out or "
                         "--db of the run)")
    out.mkdir(parents=True, exist_ok=True)
    settings = OrchestratorSettings(data_dir=out, database_url=url, trainer=args.trainer,
                                    reward_dry_run=not args.no_dry_run)
    try:
        parts = open_parts(settings, model=spec.llm)
    except DatabaseURLError as exc:
        raise UsageError(f"--db: {exc}") from None
    started = time.perf_counter()

    def say(text: str) -> None:
        print(f"[{time.perf_counter() - started:6.0f}s] {text}", file=sys.stderr, flush=True)

    def progress(event: str, data: dict) -> None:
        if event == "round":
            say(f"round {data['round']}: {data['phase']}")
        elif event == "training":
            say(f"round {data['round']}: training {data['candidates']} candidates")
        elif event == "candidate":
            score = "failed" if data["s"] is None else f"S = {data['s']:.1f}"
            say(f"  {data['candidate_id']}: {score}")

    try:
        if args.resume:
            try:
                stored = parts.runs.spec(args.resume)
            except RunNotFound:
                known = [r.id for r in parts.runs.list(limit=20).runs]
                raise UsageError(f"--resume {args.resume!r}: no such run in {parts.db.safe_url}; stored runs: "
                                 f"{', '.join(known) or 'none'}") from None
            if stored != spec:
                raise UsageError(f"--resume {args.resume!r}: the run was started with another specification "
                                 f"({stored.model_dump(mode='json')}); repeat its flags")
            run_id = args.resume
        else:
            run_id = new_run_id()
        say(f"run {run_id}: {spec.method.value} on {spec.task}, {spec.rounds} x {spec.designs} x {spec.rewards}, "
            f"budget {spec.budget}, physics {spec.physics}, llm {spec.llm}, trainer {parts.trainer.mode}; database {parts.db.safe_url}")
        try:
            outcome = run_in_foreground(parts, spec, run_id, resume=bool(args.resume), progress=progress)
        except RunBusy as exc:
            raise UsageError(str(exc)) from None
        final = parts.runs.get(run_id)
    finally:
        parts.close()
    if not isinstance(outcome, RunOutcome):
        print(f"d2c run: run {run_id} {final.state.value}: {final.error or 'stopped'}; everything finished is "
              f"stored: resume with --resume {run_id}", file=sys.stderr)
        return 1
    paths = write_outputs(outcome, out)
    print(archive_table(outcome))
    if outcome.best:
        print(f"\nbest: {outcome.best.candidate_id}, S = {outcome.best.s:.1f} (S_3d = {outcome.best.s_3d:.1f})")
    print(f"run id: {run_id} ({time.perf_counter() - started:.0f} s)")
    for name, path in paths.items():
        print(f"{name}: {path}")
    if args.report:
        import argparse

        from cli import report

        print(f"\nthe run's report (d2c report --run {run_id} --db {url} -o {args.report}):")
        return report.run(argparse.Namespace(run=run_id, experiment=None, db=url, baseline_run=None,
                                             zero_shot_run=None, no_render=False, out=args.report))
    return 0
