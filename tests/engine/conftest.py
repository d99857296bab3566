"""The engine test harness: an offline gateway with scripted answers, a fake trainer, a memory store."""

from __future__ import annotations

import pytest
from engine_fakes import FakeTrainer, ScriptedTransport

from services.llm_gateway import Gateway, GatewaySettings, InMemoryLedger
from services.orchestrator.engine.engine import Engine
from services.orchestrator.engine.step_store import InMemoryStepStore


@pytest.fixture
def harness(tmp_path):
    def make(trainer=None, checks=None):
        transport = ScriptedTransport()
        ledger = InMemoryLedger()
        settings = GatewaySettings(llm={"model": "offline", "cache_path": str(tmp_path / "cache.sqlite")})
        gateway = Gateway(settings, ledger=ledger, offline_transport=transport)
        trainer = trainer or FakeTrainer()
        store = InMemoryStepStore()
        events = []
        engine = Engine(gateway, trainer, checks, store, tmp_path / "artifacts",
                        progress=lambda e, d: events.append((e, d)))
        return engine, gateway, ledger, trainer, store, transport, events

    return make
