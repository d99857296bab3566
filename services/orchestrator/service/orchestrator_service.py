"""The service: its parts (services/orchestrator/wiring.py) and the background executor that carries out
its queued runs.

The API holds one `OrchestratorService`; `d2c serve` builds it, the tests build it with fakes
(`trainer=` any TrainerPort, `gateway_settings=`, `offline_transport=`).
"""

from __future__ import annotations

import logging
from pathlib import Path

from services.llm_gateway import GatewaySettings
from services.orchestrator.engine.ports import TrainerPort
from services.orchestrator.engine.spec import RunSpec
from services.orchestrator.service.executor import RunExecutor
from services.orchestrator.settings import OrchestratorSettings
from services.orchestrator.storage.tables import Run
from services.orchestrator.wiring import check_llm, create_run, execute_run, open_parts

logger = logging.getLogger("d2c.service")


class SubmissionError(ValueError):
    """A run specification the service cannot carry out; names the field."""

    def __init__(self, field: str, value: object, message: str):
        super().__init__(f"{field}: {message}")
        self.field, self.value, self.message = field, value, message


class OrchestratorService:
    def __init__(self, settings: OrchestratorSettings, *, trainer: TrainerPort | None = None,
                 gateway_settings: GatewaySettings | None = None, offline_transport=None):
        self.settings = settings
        self.parts = open_parts(settings, gateway_settings=gateway_settings, trainer=trainer,
                                offline_transport=offline_transport)
        self.data_dir = Path(settings.data_dir)
        self.artifact_root = settings.artifact_root
        self.db = self.parts.db
        self.runs = self.parts.runs
        self.candidates = self.parts.candidates
        self.reward_checks = self.parts.reward_checks
        self.gateway = self.parts.gateway
        self.gateway_settings = self.parts.gateway_settings
        self.redactor = self.parts.redactor
        self.trainer = self.parts.trainer
        self.executor = RunExecutor(
            self.runs, lambda run_id, owner, stop: execute_run(self.parts, run_id, owner, should_stop=stop),
            max_active_runs=settings.max_active_runs, poll_interval_s=settings.poll_interval_s,
            lease_s=settings.lease_s, paused=settings.executor_paused)

    # ---- what the API calls --------------------------------------------------------------------
    def submit(self, spec: RunSpec) -> Run:
        if spec.llm != "offline":
            from services.llm_gateway.errors import GatewayConfigError
            from services.llm_gateway.providers import resolve_route

            try:
                resolve_route(spec.llm, self.gateway_settings)
                check_llm(self.parts.preflight, spec.llm, self.redactor)  # the key and the model, before the run exists (cached)
            except GatewayConfigError as exc:
                raise SubmissionError("llm", spec.llm, self.redactor.scrub(str(exc))) from None
        run = create_run(self.parts, spec)
        logger.info("run %s: queued (%s on %s, %d x %d x %d, budget %s)", run.id, spec.method.value, spec.task,
                    spec.rounds, spec.designs, spec.rewards, spec.budget)
        self.executor.wake()
        return run

    def start(self) -> None:
        self.executor.start()

    def close(self) -> None:
        self.executor.stop(self.settings.shutdown_grace_s)
        self.parts.close()
