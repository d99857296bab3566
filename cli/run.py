"""`d2c run`: one co-design search, in process, on a SQLite file (the embedded default)."""

from __future__ import annotations

import secrets
import sys
import time
from pathlib import Path

from cli.main import UsageError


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
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--db", help="step store: a SQLite file path or sqlite:///PATH (default OUT/d2c.sqlite)")
    p.add_argument("--resume", metavar="RUN_ID", help="continue a stored run")
    p.add_argument("--trainer", choices=["batched", "local"], default="local",
                   help="local: one brax training per candidate (default); batched: a round's same-task "
                        "candidates (PPO or SAC) train in one compiled program")
    p.add_argument("--no-dry-run", action="store_true",
                   help="check reward programs statically only (faster; the trainer still refuses broken code)")
    p.set_defaults(handler=run)


def _db_path(db: str | None, out: Path) -> Path:
    if db is None:
        return out / "d2c.sqlite"
    if db.startswith("sqlite:///"):
        return Path(db[len("sqlite:///"):])
    if "://" in db:
        raise UsageError(f"--db {db!r}: `d2c run` stores steps in a SQLite file; use a path or sqlite:///PATH "
                         "(PostgreSQL runs go through `d2c serve`)")
    return Path(db)


def run(args) -> int:
    from pydantic import ValidationError

    from services.orchestrator.engine.spec import RunSpec

    try:
        spec = RunSpec(task=args.task, method=args.method, rounds=args.rounds, designs=args.designs,
                       rewards=args.rewards, budget=args.budget, llm=args.llm, seed=args.seed)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise UsageError(f"--{first['loc'][0]}: {first['msg']}") from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from services.llm_gateway import Gateway, GatewaySettings, SQLiteLedger
    from services.orchestrator.adapters import BatchedTrainer, LocalTrainer, SandboxRewardChecks
    from services.orchestrator.engine.engine import Engine
    from services.orchestrator.engine.step_store import SQLiteStepStore
    from services.orchestrator.run_outputs import archive_table, write_outputs

    store = SQLiteStepStore(_db_path(args.db, out))
    if args.resume:
        if args.resume not in store.runs():
            raise UsageError(f"--resume {args.resume!r}: no such run in {store.path}; stored runs: "
                             f"{', '.join(store.runs()) or 'none'}")
        run_id = args.resume
    else:
        run_id = f"run-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"

    env_settings = GatewaySettings()
    llm = env_settings.llm.model_copy(update={"model": spec.llm})
    if "cache_path" not in env_settings.llm.model_fields_set:
        llm = llm.model_copy(update={"cache_path": out / "llm_cache.sqlite"})
    gateway = Gateway(env_settings.model_copy(update={"llm": llm}), ledger=SQLiteLedger(out / "llm_ledger.sqlite"))
    started = time.perf_counter()

    def progress(event: str, data: dict) -> None:
        if event == "round":
            print(f"[{time.perf_counter() - started:6.0f}s] round {data['round']}: {data['phase']}", file=sys.stderr)
        elif event == "training":
            print(f"[{time.perf_counter() - started:6.0f}s] round {data['round']}: training {data['candidates']} "
                  "candidates", file=sys.stderr)
        elif event == "candidate":
            s = "failed" if data["s"] is None else f"S = {data['s']:.1f}"
            print(f"[{time.perf_counter() - started:6.0f}s]   {data['candidate_id']}: {s}", file=sys.stderr)

    checks = SandboxRewardChecks(dry_run=not args.no_dry_run)
    trainer = BatchedTrainer(checks=checks) if args.trainer == "batched" else LocalTrainer(checks=checks)
    engine = Engine(gateway, trainer, checks, store, out / "candidates", progress=progress)
    print(f"run {run_id}: {spec.method.value} on {spec.task}, {spec.rounds} x {spec.designs} x {spec.rewards}, "
          f"budget {spec.budget}, llm {spec.llm}", file=sys.stderr)
    try:
        outcome = engine.run(spec, run_id)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    finally:
        gateway.close()
    paths = write_outputs(outcome, out)
    print(archive_table(outcome))
    if outcome.best:
        print(f"\nbest: {outcome.best.candidate_id}, S = {outcome.best.s:.1f} (S_3d = {outcome.best.s_3d:.1f})")
    print(f"run id: {run_id} ({time.perf_counter() - started:.0f} s)")
    for name, path in paths.items():
        print(f"{name}: {path}")
    return 0
