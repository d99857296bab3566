"""Offline agents: valid answers for every agent role without a network or a key (model ``offline``)."""

from services.llm_gateway.offline.agent import ROLES, OfflineAgent, OfflineTransport
from services.llm_gateway.offline.context import (
    ArchiveEntry,
    CritiqueContext,
    DesignContext,
    JudgeContext,
    ParameterSpec,
    PhysicsSummary,
    ReflectionContext,
    RewardContext,
)

__all__ = [
    "ROLES",
    "ArchiveEntry",
    "CritiqueContext",
    "DesignContext",
    "JudgeContext",
    "OfflineAgent",
    "OfflineTransport",
    "ParameterSpec",
    "PhysicsSummary",
    "ReflectionContext",
    "RewardContext",
]
