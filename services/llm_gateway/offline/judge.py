"""Offline judges: one qualitative sentence per persona from the metrics in context (no numbers)."""

from __future__ import annotations

import json
from collections.abc import Mapping

import numpy as np

from services.llm_gateway.offline.context import JudgeContext

SPEED_KEYS = ("forward_velocity", "distance", "score")
LENGTH_KEYS = ("episode_length",)
FALL_KEYS = ("fall_rate",)
UPRIGHT_KEYS = ("upright", "up_z", "uprightness")
EFFORT_KEYS = ("energy", "ctrl_cost", "control_cost", "action_magnitude")
DISTINCT = 0.15  # RMS distance to the nearest archive design, in units of each parameter's range
NEAR_COPY = 0.05


def _first(values: Mapping[str, float], keys: tuple[str, ...]) -> tuple[str, float] | None:
    for key in keys:
        if key in values:
            return key, float(values[key])
    return None


def _speed(ctx: JudgeContext) -> str:
    found = _first(ctx.observed(), SPEED_KEYS)
    if found is None:
        return "The logged metrics carry no forward-progress signal, so task capability cannot be judged from them."
    key, value = found
    if key in ctx.reference and ctx.reference[key] > 0:
        ratio = value / ctx.reference[key]
        if ratio > 1.1:
            return "The morphology covers clearly more ground than the reference, showing a task-capable, fast gait."
        if ratio < 0.9:
            return "The morphology falls behind the reference in forward progress, so its gait does not exploit the body."
        return "The morphology matches the reference's forward progress without a clear speed gain."
    if value <= 0:
        return "The morphology makes no net forward progress, so it is not yet task-capable."
    return "The morphology makes steady forward progress, indicating a task-capable gait."


# Below this S_p10 / S (the robustness evaluation's ratio, seen by the stability judge) the gait counts as fragile.
FRAGILE_ROBUSTNESS = 0.7


def _stability(ctx: JudgeContext) -> str:
    observed = ctx.observed()
    robustness = observed.get("robustness")
    if robustness is not None and robustness < FRAGILE_ROBUSTNESS:
        return "The gait loses much of its distance under perturbed friction, masses and gear, so it is fragile beyond this simulator."
    length = _first(observed, LENGTH_KEYS)
    # The evaluation's own episode limit (a smoke budget's episodes are shorter than the task's) comes first.
    limit = observed.get("max_steps") or ctx.episode_limit or ctx.reference.get("episode_length")
    falls = _first(observed, FALL_KEYS)
    upright = _first(observed, UPRIGHT_KEYS)
    posture = ""
    if upright is not None:
        posture = " while tilting away from upright" if upright[1] < 0.8 else " while staying upright"
    if falls is not None:  # the fraction of episodes that ended early: the direct signal, lengths only confirm it
        if falls[1] <= 0.0:
            return f"The design survives full episodes{posture}, indicating a controllable, robust gait."
        if falls[1] < 0.5:
            return f"The design usually survives full episodes but sometimes falls{posture}, so its gait is fragile."
        return f"The design terminates well before the episode limit{posture}, indicating falls or unhealthy postures."
    if length is not None and limit:
        if length[1] < 0.9 * limit:
            return f"The design terminates well before the episode limit{posture}, indicating falls or unhealthy postures."
        return f"The design survives full episodes{posture}, indicating a controllable, robust gait."
    if upright is not None:
        return f"The design moves{posture}, though without episode lengths its fall rate is unknown."
    return "No episode-length or posture metric is logged, so falls and robustness cannot be judged."


def _efficiency(ctx: JudgeContext) -> str:
    observed = ctx.observed()
    effort = _first(observed, EFFORT_KEYS)
    progress = _first(observed, SPEED_KEYS)
    if effort is None:
        return "No control-effort metric is logged, so energy use per distance cannot be judged."
    if progress is None or progress[1] <= 0:
        return "The design spends control effort without forward progress, burning energy for no distance."
    per_progress = effort[1] / progress[1]
    ref_effort, ref_progress = ctx.reference.get(effort[0]), ctx.reference.get(progress[0])
    if ref_effort is not None and ref_progress:
        reference = ref_effort / ref_progress
        if per_progress > 1.2 * reference:
            return "The design spends more control effort per unit of progress than the reference, burning energy for distance."
        if per_progress < 0.8 * reference:
            return "The design reaches its progress with less control effort per unit of distance than the reference."
    return "The design spends control effort roughly in proportion to the progress it makes."


def _novelty(ctx: JudgeContext) -> str:
    if ctx.design is None or ctx.parameters is None:
        return "Without the design vector and its bounds, structural distinctness cannot be judged."
    others = [e.parameters for e in ctx.archive if len(e.parameters) == len(ctx.design)]
    if not others:
        return "The archive is still empty, so any structure this morphology takes is new."
    span = np.asarray([p.high - p.low for p in ctx.parameters], dtype=float)
    design = np.asarray(ctx.design, dtype=float)
    deltas = (np.asarray(others, dtype=float) - design) / span
    distances = np.sqrt(np.mean(deltas**2, axis=1))
    distances = np.where(distances > 1e-9, distances, np.inf)  # the judged design itself is usually archived
    if not np.isfinite(distances).any():
        return "The morphology is identical to its archive entry and has no other designs to differ from."
    nearest = int(np.argmin(distances))
    name = ctx.parameters[int(np.argmax(np.abs(deltas[nearest])))].name
    if distances[nearest] > DISTINCT:
        return f"The morphology is structurally distinct from every archive entry, most of all in {name}."
    if distances[nearest] < NEAR_COPY:
        return "The morphology is nearly a copy of an existing archive design, a sign of collapse into repeats."
    return f"The morphology shares its proportions with an earlier archive design and differs mainly in {name}."


_PERSONAS = {"speed": _speed, "stability": _stability, "efficiency": _efficiency, "novelty": _novelty}


def observe(ctx: JudgeContext) -> str:
    """JSON ``{"observation": "<one sentence>"}`` for the context's persona."""
    return json.dumps({"observation": f"[offline] {_PERSONAS[ctx.persona](ctx)}"})
