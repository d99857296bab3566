"""The offline agents behind the model string ``offline``: dispatch by role, and their transport.

Answers are computed from the request's structured ``context`` (docs/gateway.md), deterministically from
(seed, sample, role, phase, repair attempt). No network, no key. Every answer is marked ``[offline]``.
"""

from __future__ import annotations

import hashlib
import math
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from services.llm_gateway.errors import OfflineContextError
from services.llm_gateway.offline import critique, design, judge, reflection, reward
from services.llm_gateway.offline.context import (
    CritiqueContext,
    DesignContext,
    JudgeContext,
    ReflectionContext,
    RewardContext,
    parse_context,
)
from services.llm_gateway.request import OutputKind
from services.llm_gateway.settings import OFFLINE_MODEL
from services.llm_gateway.transport import ProviderAnswer, TransportCall

ROLES = ("design", "critique", "reward", "judge", "reflection", "single_agent")

_KINDS: dict[str, tuple[OutputKind, ...]] = {
    "design": (OutputKind.JSON,),
    "critique": (OutputKind.SENTENCE, OutputKind.TEXT),
    "reward": (OutputKind.PYTHON,),
    "judge": (OutputKind.JSON,),
    "reflection": (OutputKind.SENTENCE, OutputKind.TEXT),
}


def rng_for(seed: int, sample: int, role: str, phase: str, attempt: int) -> np.random.Generator:
    """A generator that depends only on its arguments (stable across processes and platforms)."""
    stream = zlib.crc32(f"{role}|{phase}".encode())
    return np.random.default_rng(np.random.SeedSequence([seed & 0xFFFFFFFF, sample, stream, attempt]))


def estimate_tokens(text: str) -> int:
    """About four characters per token: the offline agents have no tokenizer."""
    return math.ceil(len(text) / 4)


class OfflineAgent:
    """Answers every agent role with valid output from its context."""

    def answer(
        self,
        *,
        role: str,
        phase: str,
        context: Mapping[str, Any],
        output_kind: OutputKind,
        seed: int | None = None,
        sample: int = 0,
        attempt: int = 0,
        feedback: Sequence[str] = (),
    ) -> str:
        if role not in ROLES:
            raise OfflineContextError(f"the offline agent has no role {role!r}; known roles: {', '.join(ROLES)}")
        effective_role = role
        if role == "single_agent":
            by_kind = {OutputKind.JSON: "design", OutputKind.PYTHON: "reward"}
            effective_role = by_kind.get(output_kind, "critique")
        allowed = _KINDS[effective_role]
        if output_kind not in allowed:
            raise OfflineContextError(
                f"the offline {role!r} agent answers {' or '.join(k.value for k in allowed)}, "
                f"but the request expects output kind {output_kind.value!r}"
            )
        run_seed = seed if seed is not None else context.get("seed", 0)
        if isinstance(run_seed, bool) or not isinstance(run_seed, int):
            raise OfflineContextError(f"seed must be an integer (request.seed or context['seed']), got {run_seed!r}")
        rng = rng_for(run_seed, sample, role, phase, attempt)
        if effective_role == "design":
            ctx = parse_context(DesignContext, role, context)
            design_phase = str(context.get("phase", phase))
            return design.propose(ctx, design_phase, rng, sample, attempt)
        if effective_role == "critique":
            return critique.critique(parse_context(CritiqueContext, role, context), rng, attempt)
        if effective_role == "reward":
            return reward.compose(parse_context(RewardContext, role, context), rng, sample, attempt, feedback)
        if effective_role == "judge":
            return judge.observe(parse_context(JudgeContext, role, context))
        return reflection.reflect(parse_context(ReflectionContext, role, context))


class OfflineTransport:
    """The offline agents behind the transport protocol, so they use the gateway's cache, ledger and repair."""

    def __init__(self, agent: OfflineAgent | None = None) -> None:
        self.agent = agent or OfflineAgent()

    def send(self, call: TransportCall) -> ProviderAnswer:
        text = self.agent.answer(
            role=call.role, phase=call.phase, context=call.context, output_kind=call.output_kind,
            seed=call.seed, sample=call.sample, attempt=call.attempt, feedback=call.feedback,
        )
        prompt = "".join(m.content for m in call.messages)
        digest = hashlib.sha256(text.encode()).hexdigest()[:16]
        return ProviderAnswer(
            text=text, model=OFFLINE_MODEL, tokens_in=estimate_tokens(prompt), tokens_out=estimate_tokens(text),
            cost_usd=0.0, finish_reason="stop", response_id=f"offline-{digest}",
        )
