"""`d2c serve`: the orchestrator service — REST API, dashboard and background executor — on one box."""

from __future__ import annotations

import logging
import sys

from cli.main import UsageError


def register(subparsers) -> None:
    p = subparsers.add_parser("serve", help="run the orchestrator service (API, dashboard, background executor)")
    p.add_argument("--db", metavar="URL|PATH", help="sqlite:///PATH (default DATA_DIR/d2c.sqlite), a SQLite file "
                                                   "such as a `d2c run` folder's OUT/d2c.sqlite (its folder is then "
                                                   "the data folder unless --data-dir says otherwise), or "
                                                   "postgresql+psycopg://USER@HOST:PORT/DB [D2C_DATABASE_URL]")
    p.add_argument("--host", help="address to bind (default 127.0.0.1) [D2C_HOST]")
    p.add_argument("--port", type=int, help="port (default 8000) [D2C_PORT]")
    p.add_argument("--workers", type=int, help="0: train in this process (default); N: a Ray pool of N trainer "
                                               "actors [D2C_WORKERS]")
    p.add_argument("--gpu-workers", action="store_true", default=None,
                   help="Ray actors take one GPU each [D2C_WORKER_GPUS]")
    p.add_argument("--ray-address", help="Ray cluster for --workers: HOST:PORT of its GCS, 'auto' (the cluster "
                                         "`ray start` left on this machine) or 'local' (a private runtime; the "
                                         "default unless RAY_ADDRESS is set) [D2C_RAY_ADDRESS]")
    p.add_argument("--data-dir", help="artifacts, LLM cache, pictures, default database (default ./d2c-data) "
                                      "[D2C_DATA_DIR]")
    p.add_argument("--max-active-runs", type=int, help="runs advanced at once (default 2) [D2C_MAX_ACTIVE_RUNS]")
    p.add_argument("--paused", action="store_true", default=None,
                   help="accept runs but start none [D2C_EXECUTOR_PAUSED]")
    p.add_argument("--access-log", action="store_true", help="log every HTTP request line")
    p.set_defaults(handler=serve)


_FLAG_SETTING = {"db": "database_url", "host": "host", "port": "port", "workers": "workers",
                 "gpu_workers": "worker_gpus", "ray_address": "ray_address", "data_dir": "data_dir",
                 "max_active_runs": "max_active_runs", "paused": "executor_paused"}


def _database_file(args) -> dict:
    """`--db PATH` (no URL scheme): the SQLite file of a `d2c run` folder or a service's data folder. Its folder
    holds the artifacts the database's rows point to, so it is the data folder unless --data-dir is given."""
    from pathlib import Path

    if not args.db or "://" in args.db:
        return {}
    path = Path(args.db).expanduser()
    if not path.is_file():
        raise UsageError(f"--db {args.db!r}: no such file (give a `d2c run` folder's OUT/d2c.sqlite, a service's "
                         "DATA_DIR/d2c.sqlite, or a sqlite:/// or postgresql+psycopg:// URL)")
    overrides = {"database_url": f"sqlite:///{path.resolve()}"}
    if args.data_dir is None:
        overrides["data_dir"] = path.resolve().parent
    return overrides


def serve(args) -> int:
    from pydantic import ValidationError

    from services.orchestrator.settings import OrchestratorSettings

    overrides = {setting: getattr(args, flag) for flag, setting in _FLAG_SETTING.items()
                 if getattr(args, flag, None) is not None}
    overrides.update(_database_file(args))
    try:
        settings = OrchestratorSettings(**overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        name = str(first["loc"][0]) if first["loc"] else "settings"
        flag = next((f for f, s in _FLAG_SETTING.items() if s == name and s in overrides), None)
        where = f"--{flag.replace('_', '-')}" if flag else f"D2C_{name.upper()}"
        raise UsageError(f"{where}: {first['msg']} (got {first.get('input')!r})") from None

    import uvicorn

    from services.llm_gateway.redaction import RedactingFilter
    from services.orchestrator.api.app import create_app
    from services.orchestrator.api.auth import is_loopback
    from services.orchestrator.service import OrchestratorService
    from services.orchestrator.storage.database import DatabaseURLError

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    for name in ("d2c", "uvicorn"):  # the service's own story; libraries only warn
        logging.getLogger(name).setLevel(logging.INFO)
    try:
        service = OrchestratorService(settings)
    except DatabaseURLError as exc:
        raise UsageError(f"--db: {exc}") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    log_filter = RedactingFilter(service.redactor)
    for handler in logging.getLogger().handlers:
        handler.addFilter(log_filter)
    if not settings.token and not is_loopback(settings.host):
        print(f"d2c serve: warning: listening on {settings.host} without D2C_API_TOKEN: anyone who can reach it "
              "can read every run; changes are accepted from loopback clients only", file=sys.stderr)
    print(f"d2c serve: http://{settings.host}:{settings.port}/  database {service.db.safe_url}  data "
          f"{service.data_dir.resolve()}  trainer {service.trainer.mode}"
          f"{'  (executor paused)' if settings.executor_paused else ''}", file=sys.stderr, flush=True)
    app = create_app(service)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="info", access_log=bool(args.access_log),
                log_config=None, timeout_graceful_shutdown=int(settings.shutdown_grace_s) + 5)
    return 0
