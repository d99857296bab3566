"""Offline design agent: an evolution strategy around the archive's best, inside the design space bounds."""

from __future__ import annotations

import json

import numpy as np

from services.llm_gateway.offline.context import DesignContext

THESIS_STEP = 0.15  # thesis explores broadly (paper: "avoid tiny perturbations")
SYNTHESIS_STEP = 0.08  # synthesis revises the thesis towards the best known design
ELITE_SIZE = 4
_DECIMALS = 4


def _reflect(x: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    span = high - low
    y = np.mod(x - low, 2.0 * span)
    y = np.where(y > span, 2.0 * span - y, y)
    return np.clip(low + y, low, high)


def _anchor(ctx: DesignContext, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, str]:
    if ctx.best is not None:
        score = f" (S={ctx.best_score:.6g})" if ctx.best_score is not None else ""
        return np.asarray(ctx.best, dtype=float), f"the archive best{score}"
    scored = [e for e in ctx.archive if e.score is not None]
    if scored:
        top = max(scored, key=lambda e: e.score or 0.0)
        return np.asarray(top.parameters, dtype=float), f"the archive best (S={top.score:.6g})"
    defaults = [p.default for p in ctx.parameters]
    if all(d is not None for d in defaults):
        return np.asarray(defaults, dtype=float), "the stock design"
    return (low + high) / 2.0, "the middle of the design space"


def _elite_sigma(ctx: DesignContext, span: np.ndarray, step: float) -> np.ndarray:
    scored = sorted((e for e in ctx.archive if e.score is not None), key=lambda e: e.score or 0.0, reverse=True)
    if len(scored) < 3:
        return step * span
    elite = np.asarray([e.parameters for e in scored[:ELITE_SIZE]], dtype=float)
    spread = 1.5 * elite.std(axis=0) / span
    return span * np.clip(spread, 0.25 * step, step)


def propose(ctx: DesignContext, phase: str, rng: np.random.Generator, sample: int, attempt: int) -> str:
    """JSON ``{"parameters": [...], "description": "..."}`` for the thesis or synthesis phase."""
    low = np.asarray([p.low for p in ctx.parameters], dtype=float)
    high = np.asarray([p.high for p in ctx.parameters], dtype=float)
    span = high - low
    anchor, anchor_name = _anchor(ctx, low, high)
    anchor = np.clip(anchor, low, high)
    synthesis = phase == "synthesis"
    if synthesis:
        step = ctx.step or SYNTHESIS_STEP
        thesis = np.clip(np.asarray(ctx.thesis, dtype=float), low, high) if ctx.thesis is not None else anchor
        center = thesis + 0.5 * (anchor - thesis)
        sigma = step * span
        reference, reference_name = thesis, "the thesis"
        what = f"Synthesis (sample {sample}) recombining the thesis with {anchor_name}"
    else:
        step = ctx.step or THESIS_STEP
        center = anchor
        sigma = _elite_sigma(ctx, span, step)
        reference, reference_name = anchor, ""
        what = f"Evolution-strategy thesis (sample {sample}) around {anchor_name}"
    if attempt > 0:  # a repair: smaller step, pulled towards the known design
        shrink = 0.5 ** attempt
        center = anchor + (center - anchor) * shrink
        sigma = sigma * shrink
        what += f", repair {attempt} with a {shrink:g}x step"
    proposal = _reflect(center + sigma * rng.standard_normal(len(span)), low, high)
    proposal = np.clip(np.round(proposal, _DECIMALS), low, high)
    change = (proposal - reference) / span
    order = np.argsort(-np.abs(change))[:3]
    moved = [
        f"{ctx.parameters[i].name} {reference[i]:.3g}->{proposal[i]:.3g}" for i in order if abs(change[i]) > 1e-9
    ]
    changes = ", ".join(moved) if moved else "no parameter moved"
    source = f" from {reference_name}" if reference_name else ""
    description = f"[offline] {what}; largest changes{source}: {changes}."
    return json.dumps({"parameters": [float(v) for v in proposal], "description": description})
