"""Offline control-agent critique: one sentence from physical heuristics of the design."""

from __future__ import annotations

import numpy as np

from services.llm_gateway.offline.context import CritiqueContext

TALL_RATIO = 1.5  # COM height over half the support width above which tipping dominates
LOW_RATIO = 0.4
HEAVY = 1.3  # mass relative to the reference design
LIGHT = 0.75
LONG_DISTAL = 1.6  # distal / proximal limb length
SHORT_DISTAL = 0.6
MAX_FINDINGS = 2

_EMPHASIS = {
    "upright": "uprightness and low roll and pitch rates",
    "energy": "a torque and energy penalty",
    "smooth": "smooth, jitter-free actions",
    "progress": "steady forward progress",
    "height": "a healthy torso height",
}


def _findings(ctx: CritiqueContext) -> list[tuple[str, str]]:
    physics = ctx.physics
    findings: list[tuple[str, str]] = []
    tip = physics.com_height / (0.5 * physics.support_width)
    if tip > TALL_RATIO:
        findings.append(("a centre of mass high above a narrow support that invites roll and pitch tip-over",
                         "upright"))
    elif tip < LOW_RATIO:
        findings.append(("a low, wide stance that resists tipping but may drag the body and scuff the ground",
                         "height"))
    else:
        findings.append(("a moderate centre-of-mass height over its support", "upright"))
    if ctx.reference_physics is not None:
        mass_ratio = physics.total_mass / ctx.reference_physics.total_mass
        if mass_ratio > HEAVY:
            findings.append(("a heavy body that will demand large torques and energy per metre", "energy"))
        elif mass_ratio < LIGHT:
            findings.append(("a light body that may bounce and lose traction on impacts", "smooth"))
    if physics.limb_ratio is not None:
        if physics.limb_ratio > LONG_DISTAL:
            findings.append(("long distal segments whose swing inertia makes foot placement hard to control",
                             "smooth"))
        elif physics.limb_ratio < SHORT_DISTAL:
            findings.append(("short distal segments that limit stride length", "progress"))
    return findings


def critique(ctx: CritiqueContext, rng: np.random.Generator, attempt: int) -> str:
    findings = _findings(ctx)
    risky = [f for f in findings if not f[0].startswith("a moderate")] or findings[:1]
    # The first finding (tipping, when it is a risk) always leads; the sample picks among the others.
    rest = risky[1:] if attempt > 0 else [risky[1:][i] for i in rng.permutation(len(risky) - 1)]
    chosen = [risky[0], *rest][:MAX_FINDINGS]  # the critique is saved verbatim: keep it short
    clauses = [text for text, _ in chosen]
    body = clauses[0] if len(clauses) == 1 else ", ".join(clauses[:-1]) + " and " + clauses[-1]
    emphasis: list[str] = []
    for _, key in chosen:
        if _EMPHASIS[key] not in emphasis:
            emphasis.append(_EMPHASIS[key])
    wanted = emphasis[0] if len(emphasis) == 1 else ", ".join(emphasis[:-1]) + " and " + emphasis[-1]
    return f"[offline] The design has {body}, so the reward should stress {wanted} to expose these failure modes."
