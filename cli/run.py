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
from cli.progress_view import TrainingView
from shared.physics import PHYSICS_HELP
from shared.wording import count, shape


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
    p.add_argument("--select", default="s", choices=["s", "robust", "pareto"],
                   help="the round's winner: s (argmax S, the paper's; default), robust (argmax S_p10 under domain "
                        "randomisation) or pareto (non-dominated over S, robustness, efficiency; docs/evaluation.md)")
    p.add_argument("--robustness", default="default",
                   help="perturbation profile of the robustness evaluation: default (the task's), off, dr-default, "
                        "dr-mild (shared/robustness.py)")
    p.add_argument("--physics", default="reference", help=PHYSICS_HELP)
    p.add_argument("--out", required=True, help="output folder (artifacts, LLM cache, the default database)")
    p.add_argument("--db", help="the run database: a SQLite path, sqlite:///PATH or postgresql+psycopg://USER@HOST/DB "
                                "(default OUT/d2c.sqlite)")
    p.add_argument("--resume", metavar="RUN_ID", help="continue a stored run")
    p.add_argument("--trainer", choices=["batched", "local"], default="batched",
                   help="batched (default): a round's same-task candidates (PPO or SAC) train in one compiled "
                        "program; local: one brax training per candidate (the reference path)")
    p.add_argument("--schedule", default="full",
                   help="full (default, the paper: every candidate gets the whole budget) or halving (successive "
                        "halving of each round's candidates; the winner is always trained to the full budget)")
    p.add_argument("--eta", type=int, default=2, help="successive halving: keep the top 1/eta at each rung")
    p.add_argument("--rungs", type=int, default=2,
                   help="successive halving: rungs before the full budget (budget/eta^rungs, ..., budget/eta)")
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
                       select=args.select, robustness=args.robustness,
                       schedule=args.schedule, halving_eta=args.eta, halving_rungs=args.rungs,
                       physics=args.physics)
    except ValidationError as exc:
        first = exc.errors()[0]
        if not first["loc"]:
            raise UsageError(f"the run: {first['msg']}") from None
        flag = {"halving_eta": "eta", "halving_rungs": "rungs"}.get(str(first["loc"][0]), first["loc"][0])
        raise UsageError(f"--{flag}: {first['msg']}") from None


def run(args) -> int:
    spec = spec_from_args(args)
    out = Path(args.out)

    from services.llm_gateway.preflight import ModelUnusable
    from services.orchestrator.engine.engine import RunOutcome
    from services.orchestrator.run_outputs import archive_table, write_outputs
    from services.orchestrator.settings import OrchestratorSettings
    from services.orchestrator.storage.database import DatabaseURLError
    from services.orchestrator.storage.runs import RunNotFound, new_run_id
    from services.orchestrator.wiring import (
        RunBusy,
        check_llm,
        llm_estimate,
        open_parts,
        preflight_for,
        run_in_foreground,
    )

    url = database_url(args.db, out)
    sqlite_file = Path(url.removeprefix("sqlite:///")) if url.startswith("sqlite:///") else None
    if args.resume and sqlite_file is not None and not sqlite_file.is_file():
        raise UsageError(f"--resume {args.resume!r}: there is no run database at {sqlite_file} (give the --out or "
                         "--db of the run)")
    settings = OrchestratorSettings(data_dir=out, database_url=url, trainer=args.trainer,
                                    reward_dry_run=not args.no_dry_run)
    started = time.perf_counter()

    view: list[TrainingView] = []  # the live view of the round that trains now, if any
    waiting = [0]  # outcomes the round still owes

    def say(text: str) -> None:
        line = f"[{time.perf_counter() - started:6.0f}s] {text}"
        if view:
            view[0].say(line)
        else:
            print(line, file=sys.stderr, flush=True)

    def end_view() -> None:
        if view:
            view.pop().close()

    # The key and the model first: nothing is created (folder, database, run) for a model that cannot answer.
    try:
        checks = check_llm(preflight_for(settings, model=spec.llm), spec.llm)
    except ModelUnusable as exc:
        raise UsageError(f"--llm {spec.llm}: {exc}") from None
    for check in checks:
        say(f"{check.message}{' (cached verdict)' if check.cached else ''}")
        if check.warning:
            say(f"warning: {check.warning}")
    out.mkdir(parents=True, exist_ok=True)
    try:
        parts = open_parts(settings, model=spec.llm)
    except DatabaseURLError as exc:
        raise UsageError(f"--db: {exc}") from None

    def progress(event: str, data: dict) -> None:
        if event == "round":
            end_view()
            say(f"round {data['round']}: {data['phase']}")
        elif event == "training":
            end_view()
            say(f"round {data['round']}: training {count(data['candidates'], 'candidate')}")
            view.append(TrainingView(prefix="         ", waiting=f"round {data['round']}: starting the trainer"))
            waiting[0] = data["candidates"]
        elif event == "candidate_progress":
            if view:
                view[0].update(data["candidate_id"], label=f"r{data['round']} {data['candidate_id']}", **{
                    k: data[k] for k in ("phase", "steps", "total_steps", "steps_per_second", "cache_hit")})
        elif event == "candidate":
            score = "failed" if data["s"] is None else f"S = {data['s']:.1f}"
            say(f"  {data['candidate_id']}: {score}")
            waiting[0] -= 1
            if waiting[0] <= 0:  # the round's last outcome: its bars are final
                end_view()
        elif event == "run_done":
            end_view()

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
        say(f"run {run_id}: {spec.method.value} on {spec.task}, {shape(spec.rounds, spec.designs, spec.rewards, 'x')}, "
            f"budget {spec.budget}, physics {spec.physics}, llm {spec.llm}, trainer {parts.trainer.mode}; database {parts.db.safe_url}")
        if not args.resume:
            say(llm_estimate(parts, spec).line())
        try:
            outcome = run_in_foreground(parts, spec, run_id, resume=bool(args.resume), progress=progress)
        except RunBusy as exc:
            raise UsageError(str(exc)) from None
        finally:
            end_view()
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
