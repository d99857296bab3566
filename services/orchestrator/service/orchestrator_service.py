"""The service's parts, assembled from its settings: database, gateway, trainers, executor.

The API holds one `OrchestratorService`; `d2c serve` builds it, the tests build it with fakes
(`trainer=` any TrainerPort, `gateway_settings=`, `offline_transport=`).
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable
from pathlib import Path

from services.llm_gateway import Gateway, GatewaySettings
from services.llm_gateway.redaction import Redactor
from services.orchestrator.engine.engine import Engine, candidate_budget
from services.orchestrator.engine.ports import TrainerPort
from services.orchestrator.engine.spec import RunSpec
from services.orchestrator.service.executor import RunExecutor
from services.orchestrator.service.run_adapters import (
    PhaseTrackingLLM,
    RecordingRewardChecks,
    RunContext,
    RunProgress,
    RunTrainer,
)
from services.orchestrator.service.settings import ServiceSettings
from services.orchestrator.service.trainers import InProcessTrainer, RayPoolTrainer
from services.orchestrator.storage.candidates import CandidateStore
from services.orchestrator.storage.database import Database
from services.orchestrator.storage.ledger import DatabaseLedger
from services.orchestrator.storage.reward_checks import RewardCheckStore
from services.orchestrator.storage.runs import RunStore
from services.orchestrator.storage.step_store import DatabaseStepStore
from services.orchestrator.storage.tables import Run

logger = logging.getLogger("d2c.service")


class SubmissionError(ValueError):
    """A run specification the service cannot carry out; names the field."""

    def __init__(self, field: str, value: object, message: str):
        super().__init__(f"{field}: {message}")
        self.field, self.value, self.message = field, value, message


def load_trainer_factory(path: str) -> Callable[[ServiceSettings], TrainerPort]:
    module_name, _, attr = path.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"D2C_TRAINER_FACTORY={path!r} cannot be loaded: {exc}") from None
    if not callable(factory):
        raise ValueError(f"D2C_TRAINER_FACTORY={path!r} is not callable")
    return factory


class OrchestratorService:
    def __init__(self, settings: ServiceSettings, *, trainer: TrainerPort | None = None,
                 gateway_settings: GatewaySettings | None = None, offline_transport=None):
        self.settings = settings
        self.data_dir = Path(settings.data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.artifact_root = settings.artifact_root
        self.artifact_root.mkdir(parents=True, exist_ok=True)
        self.db = Database(settings.resolved_database_url)
        self.db.upgrade()
        self.runs = RunStore(self.db)
        self.candidates = CandidateStore(self.db, self.artifact_root)
        self.reward_checks = RewardCheckStore(self.db)

        gateway_settings = gateway_settings if gateway_settings is not None else GatewaySettings()
        if "cache_path" not in gateway_settings.llm.model_fields_set:
            llm = gateway_settings.llm.model_copy(update={"cache_path": self.data_dir / "llm_cache.sqlite"})
            gateway_settings = gateway_settings.model_copy(update={"llm": llm})
        self.gateway_settings = gateway_settings
        self.gateway = Gateway(gateway_settings, ledger=DatabaseLedger(self.db), offline_transport=offline_transport)
        self.redactor = Redactor([*gateway_settings.secret_values(), *([settings.token] if settings.token else []),
                                  *([self.db.url.password] if self.db.url.password else [])])

        self.trainer = self._build_trainer(trainer)
        self.executor = RunExecutor(self.runs, self._make_engine, max_active_runs=settings.max_active_runs,
                                    poll_interval_s=settings.poll_interval_s, lease_s=settings.lease_s,
                                    paused=settings.executor_paused, redact=self.redactor.scrub)

    def _build_trainer(self, trainer: TrainerPort | None) -> InProcessTrainer | RayPoolTrainer:
        if trainer is not None:
            return InProcessTrainer(trainer, mode="custom")
        if self.settings.trainer_factory:
            return InProcessTrainer(load_trainer_factory(self.settings.trainer_factory)(self.settings), mode="custom")
        if self.settings.workers == 0:
            if self.gateway_settings.secret_values():
                logger.warning("training in the service process (--workers 0) while provider keys are configured: "
                               "LLM-written reward code runs beside them; use --workers N to train in scrubbed "
                               "Ray actors")
            return InProcessTrainer()
        return RayPoolTrainer(self.settings.workers, use_gpus=self.settings.worker_gpus,
                              address=self.settings.ray_address)

    def _make_engine(self, run_id: str, should_stop: Callable[[], bool]) -> Engine:
        context = RunContext(run_id)
        return Engine(PhaseTrackingLLM(self.gateway, self.runs, context),
                      RunTrainer(self.trainer, self.candidates, self.reward_checks, context),
                      RecordingRewardChecks(self.reward_checks, dry_run=self.settings.reward_dry_run),
                      DatabaseStepStore(self.db, self.artifact_root), self.artifact_root,
                      progress=RunProgress(self.runs, context), should_stop=should_stop)

    # ---- what the API calls --------------------------------------------------------------------
    def submit(self, spec: RunSpec) -> Run:
        if spec.llm != "offline":
            from services.llm_gateway.errors import GatewayConfigError
            from services.llm_gateway.providers import resolve_route

            try:
                resolve_route(spec.llm, self.gateway_settings)
            except GatewayConfigError as exc:
                raise SubmissionError("llm", spec.llm, self.redactor.scrub(str(exc))) from None
        run = self.runs.create(spec, candidate_budget(spec))
        logger.info("run %s: queued (%s on %s, %d x %d x %d, budget %s)", run.id, spec.method.value, spec.task,
                    spec.rounds, spec.designs, spec.rewards, spec.budget)
        self.executor.wake()
        return run

    def start(self) -> None:
        self.executor.start()

    def close(self) -> None:
        self.executor.stop(self.settings.shutdown_grace_s)
        self.trainer.close()
        self.gateway.close()
        self.db.dispose()
