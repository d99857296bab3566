"""The orchestrator service: settings, the parts it is built of, and its background executor."""

from services.orchestrator.service.executor import RunExecutor
from services.orchestrator.service.orchestrator_service import OrchestratorService, SubmissionError
from services.orchestrator.service.settings import ServiceSettings

__all__ = ["OrchestratorService", "RunExecutor", "ServiceSettings", "SubmissionError"]
