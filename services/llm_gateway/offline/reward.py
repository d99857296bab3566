"""Offline reward agent: composes the paper's shaping motifs with sampled weights.

Motifs (paper, appendix "Reward Similarity and D2C Reward Functions"): a bounded forward term via tanh, an
uprightness term, a smoothness penalty jp.mean((action - prev_action)**2), an energy penalty
jp.mean(action**2), and a backward-motion penalty. Only keys listed in ``metrics_keys`` are read.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from services.llm_gateway.errors import OfflineContextError
from services.llm_gateway.offline.context import FORWARD_KEYS, RewardContext

_SIGNATURE_ARGS = "obs, action, prev_action, dt, metrics"


def _mentioned(keys: Sequence[str], feedback: Sequence[str]) -> set[str]:
    text = "\n".join(feedback)
    return {k for k in keys if re.search(rf"""['"]{re.escape(k)}['"]""", text)}


def _num(value: float) -> str:
    return f"{value:.3g}"


def _wants(critique: str | None, *words: str) -> bool:
    lowered = (critique or "").lower()
    return any(w in lowered for w in words)


def compose(ctx: RewardContext, rng: np.random.Generator, sample: int, attempt: int,
            feedback: Sequence[str]) -> str:
    """A fenced ```python block defining ``ctx.function_name(obs, action, prev_action, dt, metrics)``."""
    avoid = _mentioned(ctx.metrics_keys, feedback) if attempt > 0 else set()
    candidates = ctx.forward_candidates()
    if not candidates:
        raise OfflineContextError(
            f"offline 'reward' agent needs a forward-progress metric: set context['forward_key'] or list one of "
            f"{list(FORWARD_KEYS)} in metrics_keys (got {ctx.metrics_keys})"
        )
    forward_key = next((k for k in candidates if k not in avoid), candidates[0])
    upright_key = ctx.upright()
    height_key = ctx.height()
    minimal = attempt >= 2  # last repair: forward progress and energy only

    # Draw every weight whatever the inclusion, so one term's presence does not shift the others.
    w_forward, temp_forward = rng.uniform(1.5, 3.0), rng.uniform(1.0, 4.0)
    w_upright, temp_upright = rng.uniform(0.3, 1.0), rng.uniform(2.0, 6.0)
    w_height, scale_height = rng.uniform(0.05, 0.2), rng.uniform(0.15, 0.35)
    w_smooth = rng.uniform(0.02, 0.12)
    w_energy = rng.uniform(0.02, 0.1)
    w_backward, temp_backward = rng.uniform(0.1, 1.0), rng.uniform(0.5, 1.5)
    draws = rng.random(5)
    critique = ctx.critique
    use_upright = (upright_key is not None and upright_key not in avoid and not minimal
                   and (draws[0] < 0.85 or _wants(critique, "upright", "tip", "roll", "pitch", "fall")))
    use_height = (height_key is not None and height_key not in avoid and not minimal and draws[1] < 0.5)
    use_smooth = not minimal and (draws[2] < 0.8 or _wants(critique, "jitter", "smooth", "oscillat", "bounce"))
    use_energy = minimal or draws[3] < 0.9 or _wants(critique, "energy", "torque", "effort")
    use_backward = not minimal and draws[4] < 0.7
    if not (use_smooth or use_energy or use_backward):
        use_energy = True

    lines = [f'    forward = metrics["{forward_key}"]',
             f"    temp_forward = {_num(temp_forward)}",
             f"    r_forward = {_num(w_forward)} * jp.tanh(forward / temp_forward)"]
    terms, components, motifs = ["r_forward"], {"forward": "r_forward"}, ["bounded forward progress"]
    if use_upright:
        lines += [f"    temp_upright = {_num(temp_upright)}",
                  f'    r_upright = {_num(w_upright)} * jp.exp(-temp_upright * (1.0 - metrics["{upright_key}"]) ** 2)']
        terms.append("+ r_upright")
        components["upright"] = "r_upright"
        motifs.append("uprightness")
    if use_height:
        lines += [f"    scale_height = {_num(scale_height)}",
                  f'    p_height = {_num(w_height)} * jp.tanh(((metrics["{height_key}"] - {_num(ctx.target_height or 0.0)})'
                  " / scale_height) ** 2)"]
        terms.append("- p_height")
        components["height"] = "-p_height"
        motifs.append("torso height")
    if use_smooth:
        lines.append(f"    p_smooth = {_num(w_smooth)} * jp.mean((action - prev_action) ** 2)")
        terms.append("- p_smooth")
        components["smoothness"] = "-p_smooth"
        motifs.append("smoothness")
    if use_energy:
        lines.append(f"    p_energy = {_num(w_energy)} * jp.mean(action ** 2)")
        terms.append("- p_energy")
        components["energy"] = "-p_energy"
        motifs.append("energy")
    if use_backward:
        lines += [f"    temp_backward = {_num(temp_backward)}",
                  f"    p_backward = {_num(w_backward)} * jp.tanh(jp.maximum(-forward, 0.0) / temp_backward)"]
        terms.append("- p_backward")
        components["backward"] = "-p_backward"
        motifs.append("backward-motion")
    motif_text = ", ".join(motifs[:-1]) + " and " + motifs[-1] + " terms" if len(motifs) > 1 else motifs[0]
    repair = f", repair {attempt}" if attempt else ""
    docstring = f'    """[offline] Composes {motif_text} (sample {sample}{repair})."""'
    component_lines = ["    reward_components = {"]
    component_lines += [f'        "{name}": {expr},' for name, expr in components.items()]
    component_lines.append("    }")
    body = [
        f"def {ctx.function_name}({_SIGNATURE_ARGS}):",
        docstring,
        *lines,
        "    reward = " + " ".join(terms),
        *component_lines,
        "    return reward, reward_components",
    ]
    return "```python\n" + "\n".join(body) + "\n```"
