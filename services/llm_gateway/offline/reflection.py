"""Offline reflection: one sentence on the archive's trend across rounds."""

from __future__ import annotations

import numpy as np

from services.llm_gateway.offline.context import ReflectionContext


def reflect(ctx: ReflectionContext) -> str:
    scored = [e for e in ctx.archive if e.score is not None]
    if not scored:
        return "[offline] No archived candidate has a score yet, so the next round should explore broadly."
    rounds = sorted({e.round if e.round is not None else 0 for e in scored})
    winners = {r: max((e for e in scored if (e.round or 0) == r), key=lambda e: e.score or 0.0) for r in rounds}
    best_so_far, stalled, best_round = float("-inf"), 0, rounds[0]
    for r in rounds:
        score = winners[r].score or 0.0
        if score > best_so_far:
            best_so_far, stalled, best_round = score, 0, r
        else:
            stalled += 1
    if len(rounds) < 2:
        return f"[offline] Round {rounds[0]} set the first best score, so the next round should test its strongest traits."
    if stalled:
        return (f"[offline] The best score has not improved for {stalled} round(s) since round {best_round}, "
                "so the next proposals should make larger structural changes.")
    previous = winners[rounds[-2]].parameters
    latest = winners[rounds[-1]].parameters
    if ctx.parameters is not None and len(previous) == len(latest) == len(ctx.parameters):
        span = np.asarray([p.high - p.low for p in ctx.parameters], dtype=float)
        moved = np.abs(np.asarray(latest, dtype=float) - np.asarray(previous, dtype=float)) / span
        names = [ctx.parameters[i].name for i in np.argsort(-moved)[:2] if moved[i] > 1e-9]
        if names:
            return (f"[offline] The best score rose in round {rounds[-1]} with changes to {' and '.join(names)}, "
                    "so the next round should keep exploring in that direction.")
    return f"[offline] The best score rose in round {rounds[-1]}, so the next round should refine the new best."
