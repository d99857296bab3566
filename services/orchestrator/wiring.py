"""The one place a run's parts are assembled and an Engine is built.

`d2c run`, `d2c serve`, `d2c experiment` and the report loader all come here:

    parts = open_parts(settings)                    # database, gateway, trainer, stores, from one settings object
    outcome = execute_run(parts, run_id, owner)      # a queued run, carried out (the executor and `d2c run`)
    engine = parts.engine_for(run_id)                # an Engine on the database, for callers that drive runs
    engine = replay_engine(steps)                    # an Engine that only replays stored steps (reports)

Every run lives in the same database schema (SQLite file by default, PostgreSQL by URL): the
service's, the CLI's and the experiments' runs are the same rows, so any of them opens in the
dashboard and the report.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from services.llm_gateway import Gateway, GatewaySettings
from services.llm_gateway.preflight import ModelCheck, ModelUnusable, Preflight
from services.llm_gateway.redaction import Redactor
from services.orchestrator.engine.engine import Engine, RunCancelled, RunOutcome
from services.orchestrator.engine.ports import LLMPort, TrainerPort
from services.orchestrator.engine.spec import RunSpec
from services.orchestrator.run_adapters import (
    PhaseTrackingLLM,
    RecordingRewardChecks,
    RunContext,
    RunProgress,
    RunTrainer,
    TrainingProgress,
)
from services.orchestrator.settings import OrchestratorSettings
from services.orchestrator.storage.candidates import CandidateStore
from services.orchestrator.storage.database import Database
from services.orchestrator.storage.ledger import DatabaseLedger
from services.orchestrator.storage.reward_checks import RewardCheckStore
from services.orchestrator.storage.runs import RunStore
from services.orchestrator.storage.states import RunState
from services.orchestrator.storage.step_store import DatabaseStepStore
from services.orchestrator.trainers import TrainerBackend, build_backend

logger = logging.getLogger("d2c.runs")

Progress = Callable[[str, dict], None]


def new_owner(kind: str) -> str:
    """An executor id `host:pid:kind-hex`; the executor's orphan check reads host and pid back."""
    return f"{socket.gethostname()}:{os.getpid()}:{kind}-{uuid.uuid4().hex[:8]}"


@dataclass
class RunParts:
    """What every run of one process shares: settings, database and its stores, gateway, trainer backend."""

    settings: OrchestratorSettings
    db: Database
    runs: RunStore
    candidates: CandidateStore
    reward_checks: RewardCheckStore
    gateway: LLMPort
    gateway_settings: GatewaySettings
    trainer: TrainerBackend
    redactor: Redactor
    preflight: Preflight | None = None

    @property
    def artifact_root(self) -> Path:
        return self.settings.artifact_root

    def engine_for(self, run_id: str, should_stop: Callable[[], bool] | None = None,
                   progress: Progress | None = None) -> Engine:
        """The Engine for run `run_id`: its steps in the database, its phases and candidates recorded as they
        happen, its reward programs checked by the sandbox (verdicts kept), its jobs sent to the shared trainer."""
        context = RunContext(run_id)
        tracker = RunProgress(self.runs, context)

        def on_progress(event: str, data: dict) -> None:
            tracker(event, data)
            if progress is not None:
                progress(event, data)

        training = TrainingProgress(self.runs, context, forward=progress)
        return Engine(PhaseTrackingLLM(self.gateway, self.runs, context),
                      RunTrainer(self.trainer, self.candidates, self.reward_checks, context, progress=training,
                                 render_videos=self.settings.render_videos),
                      RecordingRewardChecks(self.reward_checks, dry_run=self.settings.reward_dry_run),
                      DatabaseStepStore(self.db, self.artifact_root), self.artifact_root,
                      progress=on_progress, should_stop=should_stop)

    def close(self) -> None:
        self.trainer.close()
        close = getattr(self.gateway, "close", None)
        if callable(close):
            close()
        self.db.dispose()


def gateway_settings_for(settings: OrchestratorSettings, gateway_settings: GatewaySettings | None = None,
                         model: str | None = None) -> GatewaySettings:
    """The gateway's settings (from the environment unless given), its response cache in the data folder
    unless one was configured, and `model` as the default model when given."""
    gateway_settings = gateway_settings if gateway_settings is not None else GatewaySettings()
    llm = gateway_settings.llm
    if "cache_path" not in llm.model_fields_set:
        llm = llm.model_copy(update={"cache_path": Path(settings.data_dir) / "llm_cache.sqlite"})
    if model is not None:
        llm = llm.model_copy(update={"model": model})
    return gateway_settings.model_copy(update={"llm": llm})


def open_database(settings: OrchestratorSettings) -> Database:
    """The run database at its newest schema (earlier `d2c run` folders are adopted: storage/legacy.py)."""
    db = Database(settings.resolved_database_url)
    try:
        db.upgrade()
    except BaseException:
        db.dispose()
        raise
    return db


def open_parts(settings: OrchestratorSettings, *, gateway_settings: GatewaySettings | None = None,
               model: str | None = None, trainer: TrainerPort | None = None, gateway: LLMPort | None = None,
               offline_transport=None) -> RunParts:
    """Every part a process needs to carry out runs, from one settings object.

    `trainer` (any TrainerPort) and `gateway` replace the built ones (tests, custom clusters);
    `offline_transport` stands in for the offline agents' transport (tests)."""
    data_dir = Path(settings.data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    settings.artifact_root.mkdir(parents=True, exist_ok=True)
    db = open_database(settings)
    try:
        gateway_settings = gateway_settings_for(settings, gateway_settings, model)
        if gateway is None:
            gateway = Gateway(gateway_settings, ledger=DatabaseLedger(db), offline_transport=offline_transport)
        redactor = Redactor([*gateway_settings.secret_values(), *([settings.token] if settings.token else []),
                             *([db.url.password] if db.url.password else [])])
        if trainer is None and settings.trainer_kind != "ray" and gateway_settings.secret_values():
            logger.warning("training in this process while provider keys are configured: LLM-written reward code "
                           "runs beside them; use --workers N to train in scrubbed Ray actors")
        backend = build_backend(settings, trainer)
    except BaseException:
        db.dispose()
        raise
    preflight = preflight_for(settings, gateway_settings)
    return RunParts(settings=settings, db=db, runs=RunStore(db), candidates=CandidateStore(db, settings.artifact_root),
                    reward_checks=RewardCheckStore(db), gateway=gateway, gateway_settings=gateway_settings,
                    trainer=backend, redactor=redactor, preflight=preflight)


# ---- before a run is created -------------------------------------------------------------------------
PREFLIGHT_FILE = "llm_preflight.json"


def preflight_for(settings: OrchestratorSettings, gateway_settings: GatewaySettings | None = None,
                  model: str | None = None) -> Preflight | None:
    """The model preflight of these settings (None when D2C_LLM__PREFLIGHT=false); its verdicts are cached in
    the data folder (PREFLIGHT_FILE), where that folder exists."""
    if gateway_settings is None:
        gateway_settings = gateway_settings_for(settings, model=model)
    if not gateway_settings.llm.preflight:
        return None
    return Preflight(gateway_settings, cache_path=Path(settings.data_dir) / PREFLIGHT_FILE)


def check_llm(preflight: Preflight | None, model: str, redactor: Redactor | None = None) -> list[ModelCheck]:
    """The preflight of `model` (and its fallbacks, until one passes): docs/gateway.md, "Preflight". Raises
    ModelUnusable (its message names the missing variable or the failing model) when none is usable; the
    offline agents, and D2C_LLM__PREFLIGHT=false (preflight None), skip it."""
    if preflight is None or model == "offline":
        return []
    try:
        return preflight.check_chain(model)
    except ModelUnusable as exc:
        if redactor is None:
            raise
        raise ModelUnusable([c.model_copy(update={"message": redactor.scrub(c.message)})
                             for c in exc.checks]) from None


def llm_estimate(parts: RunParts, spec: RunSpec):
    """The run's estimated LLM use (services/orchestrator/llm_budget.py), from this database's ledger history."""
    from services.orchestrator.llm_budget import estimate, token_history

    return estimate(spec, token_history(parts.db))


def create_run(parts: RunParts, spec: RunSpec, run_id: str | None = None):
    """A queued run, its estimated LLM use stored with it (event `llm_estimate`, shown in its detail)."""
    from services.orchestrator.engine.engine import candidate_budget

    try:
        events = [("llm_estimate", llm_estimate(parts, spec).model_dump(mode="json"))]
    except Exception:  # an estimate is a courtesy: never the reason a run is not created
        logger.exception("could not estimate the LLM use of a %s run", spec.method.value)
        events = []
    return parts.runs.create(spec, candidate_budget(spec), run_id=run_id, events=events)


# ---- carrying out one run ----------------------------------------------------------------------------
class RunBusy(RuntimeError):
    """The run is being advanced by another live executor."""


def execute_run(parts: RunParts, run_id: str, owner: str, *, should_stop: Callable[[], bool] | None = None,
                progress: Progress | None = None) -> RunOutcome | None:
    """Carry out run `run_id`, claimed by `owner`, to its end: succeeded, failed (the error recorded,
    redacted), cancelled, or back in the queue when `should_stop` says so without a cancel request.
    Returns the outcome when it succeeded. Exceptions other than the engine's are recorded, then re-raised
    only when they are not ordinary errors (KeyboardInterrupt, SystemExit)."""
    runs = parts.runs

    def stop() -> bool:
        return runs.cancel_requested(run_id) or (should_stop is not None and should_stop())

    try:
        spec = runs.spec(run_id)
        outcome = parts.engine_for(run_id, stop, progress).run(spec, run_id)
        runs.close_rounds(run_id)
        runs.finish(run_id, owner, RunState.SUCCEEDED)
        logger.info("run %s: succeeded", run_id)
        return outcome
    except RunCancelled as stopped:
        if runs.cancel_requested(run_id):
            runs.finish(run_id, owner, RunState.CANCELLED)
            logger.info("run %s: cancelled (%s)", run_id, stopped.where)
        else:
            runs.finish(run_id, owner, RunState.QUEUED)
            logger.info("run %s: paused before %s; back in the queue", run_id, stopped.where)
        return None
    except BaseException as exc:
        message = parts.redactor.scrub(f"{type(exc).__name__}: {exc}")[:4000]
        logger.error("run %s: failed: %s", run_id, message)
        try:
            runs.finish(run_id, owner, RunState.FAILED, error=message)
        except Exception:
            logger.exception("run %s: could not record the failure", run_id)
        if not isinstance(exc, Exception):
            raise
        return None


def run_in_foreground(parts: RunParts, spec: RunSpec, run_id: str, *, resume: bool = False,
                      progress: Progress | None = None, heartbeat_s: float | None = None) -> RunOutcome | None:
    """`d2c run`: create (or, with `resume`, reopen) run `run_id` in the database and carry it out in this
    process, keeping its lease alive so that a `d2c serve` on the same database never takes it over."""
    runs = parts.runs
    if resume:
        run = runs.get(run_id)
        if run.state.active:
            raise RunBusy(f"run {run_id!r} is {run.state.value} (owner {run.owner}); stop that process first")
        if run.state is RunState.SUCCEEDED:  # finished: its outcome is replayed from the stored steps, nothing runs
            return parts.engine_for(run_id, progress=progress).run(spec, run_id)
        if run.state is not RunState.QUEUED:
            runs.resume(run_id)
    else:
        create_run(parts, spec, run_id)
    owner = new_owner("cli")
    if run_id not in runs.claim(owner, 1, only=run_id):
        raise RunBusy(f"run {run_id!r} was taken by another executor")
    beat = _Heartbeat(runs, owner, [run_id], heartbeat_s or parts.settings.lease_s / 3)
    try:
        return execute_run(parts, run_id, owner, progress=progress)
    finally:
        beat.stop()


class _Heartbeat:
    def __init__(self, runs: RunStore, owner: str, run_ids: Iterable[str], every_s: float):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, args=(runs, owner, list(run_ids), every_s),
                                        name="d2c-heartbeat", daemon=True)
        self._thread.start()

    def _loop(self, runs: RunStore, owner: str, run_ids: list[str], every_s: float) -> None:
        while not self._stop.wait(every_s):
            try:
                runs.heartbeat(owner, run_ids)
            except Exception:  # the database may be briefly unreachable; the next beat tries again
                logger.exception("heartbeat failed")

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


# ---- replaying stored steps (reports) ------------------------------------------------------------------
def replay_engine(llm: LLMPort, trainer: TrainerPort, store) -> Engine:
    """An Engine over a store of already-stored steps, whose LLM and trainer refuse every call: running it
    rebuilds a run's outcome exactly as it was decided, and asks and trains nothing."""
    return Engine(llm, trainer, None, store, Path("/nonexistent"))
