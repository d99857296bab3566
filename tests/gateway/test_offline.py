"""Offline agents: valid, deterministic answers for every role, through the full gateway path."""

from __future__ import annotations

import ast
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel, Field

import services.llm_gateway.offline as offline_package
from services.llm_gateway import (
    Gateway,
    GatewaySettings,
    LLMRequest,
    OfflineContextError,
    Outcome,
    OutputSpec,
)
from services.llm_gateway.offline import OfflineAgent
from services.llm_gateway.request import OutputKind

ANT_DEFAULT = [0.25, 0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.08, 0.08, 0.08]
ANT_BOUNDS = [(0.05, 1.0)] + [(0.05, 0.8)] * 4 + [(0.05, 1.5)] * 2 + [(0.01, 0.3)] * 3
ANT_NAMES = ["torso_radius", "hip_x", "hip_y", "thigh_x", "thigh_y", "shin_x", "shin_y", "hip_r", "thigh_r", "shin_r"]
ANT_BEST = [0.25, 0.45, 0.65, 0.4, 0.35, 0.3, 0.25, 0.14, 0.17, 0.13]
PARAMETERS = [{"name": n, "low": lo, "high": hi, "default": d}
              for n, (lo, hi), d in zip(ANT_NAMES, ANT_BOUNDS, ANT_DEFAULT, strict=True)]
METRICS_KEYS = ["forward_reward", "up_z", "torso_height", "reward_ctrl"]


class DesignAnswer(BaseModel):
    parameters: list[float] = Field(min_length=10, max_length=10)
    description: str


class JudgeAnswer(BaseModel):
    observation: str | None


@pytest.fixture
def gateway(tmp_path):
    with Gateway(GatewaySettings(llm={"model": "offline", "cache_path": str(tmp_path / "c.sqlite")})) as g:
        yield g


def _design(gateway: Gateway, *, sample: int = 0, seed: int = 3, phase: str = "thesis", **context: object):
    request = LLMRequest(role="design", phase=phase, sample=sample, seed=seed,
                         messages=[{"role": "user", "content": "Design an ant."}],
                         output=OutputSpec.for_json(DesignAnswer),
                         context={"task": "ant", "parameters": PARAMETERS, **context})
    return gateway.complete(request)


def _answer(role: str, kind: OutputKind, context: dict, **kwargs: object) -> str:
    return OfflineAgent().answer(role=role, phase=role, context=context, output_kind=kind, **kwargs)  # type: ignore[arg-type]


def test_thesis_is_an_es_step_around_the_best_within_bounds(gateway):
    result = _design(gateway, best=ANT_BEST, best_score=39736.0)
    assert result.ok and result.offline and result.model == "offline"
    proposal = np.asarray(result.value.parameters)
    low, high = np.asarray(ANT_BOUNDS).T
    assert np.all(proposal >= low) and np.all(proposal <= high)
    step = np.abs(proposal - np.asarray(ANT_BEST)) / (high - low)
    assert 0.0 < step.mean() < 0.4  # a real move, of the ES step's order (0.15 of each range)
    description = result.value.description
    assert description.startswith("[offline] Evolution-strategy thesis (sample 0) around the archive best (S=39736)")
    biggest = ANT_NAMES[int(np.argmax(step))]
    assert f"{biggest} " in description  # names what changed most


def test_design_is_deterministic_per_seed_and_sample(gateway, tmp_path):
    first = [_design(gateway, sample=i, best=ANT_BEST).value.parameters for i in range(3)]
    other = Gateway(GatewaySettings(llm={"model": "offline", "cache_mode": "off"}))
    again = [_design(other, sample=i, best=ANT_BEST).value.parameters for i in range(3)]
    assert first == again  # same seed and samples, no cache involved in the second gateway
    assert len({tuple(p) for p in first}) == 3
    assert _design(other, sample=0, seed=4, best=ANT_BEST).value.parameters != first[0]


def test_design_without_best_starts_from_the_stock_design_and_synthesis_recombines(gateway):
    thesis = _design(gateway).value
    assert "around the stock design" in thesis.description
    synthesis = _design(gateway, phase="synthesis", thesis=thesis.parameters, best=ANT_BEST).value
    assert synthesis.description.startswith("[offline] Synthesis (sample 0) recombining the thesis with")
    midpoint = (np.asarray(thesis.parameters) + np.asarray(ANT_BEST)) / 2
    span = np.asarray([hi - lo for lo, hi in ANT_BOUNDS])
    assert np.abs((np.asarray(synthesis.parameters) - midpoint) / span).mean() < 0.15


def test_elite_spread_narrows_the_step():
    archive = [{"parameters": [v + 0.001 * k for v in ANT_BEST], "score": 100.0 - k} for k in range(4)]
    narrow = json.loads(_answer("design", OutputKind.JSON, {"parameters": PARAMETERS, "best": ANT_BEST,
                                                              "archive": archive}))["parameters"]
    wide = json.loads(_answer("design", OutputKind.JSON, {"parameters": PARAMETERS, "best": ANT_BEST}))["parameters"]
    span = np.asarray([hi - lo for lo, hi in ANT_BOUNDS])
    move = lambda p: np.abs((np.asarray(p) - np.asarray(ANT_BEST)) / span).mean()  # noqa: E731
    assert move(narrow) < move(wide)


def test_domain_validator_rejection_is_repaired_with_a_smaller_step(gateway):
    calls: list[list[float]] = []

    def reject_first(value: DesignAnswer) -> list[str] | None:
        calls.append(value.parameters)
        return ["hip_y must be < 0.5"] if len(calls) == 1 else None

    request = LLMRequest(role="design", phase="thesis", seed=1, messages=[{"role": "user", "content": "d"}],
                         output=OutputSpec.for_json(DesignAnswer, validators=[reject_first]),
                         context={"parameters": PARAMETERS, "best": ANT_BEST})
    result = gateway.complete(request)
    assert result.ok and len(result.attempts) == 2 and calls[0] != calls[1]
    assert "repair 1 with a 0.5x step" in result.value.description
    entries = gateway.ledger.entries()
    assert [(e.outcome, e.answered_by, e.offline) for e in entries] == [
        (Outcome.INVALID, "offline", True), (Outcome.OK, "offline", True)]


def test_critique_is_one_sentence_from_the_physics():
    tall = {"physics": {"total_mass": 12.0, "com_height": 0.9, "support_width": 0.5, "limb_ratio": 2.2},
            "reference_physics": {"total_mass": 6.0, "com_height": 0.6, "support_width": 1.0}}
    text = _answer("critique", OutputKind.SENTENCE, tall, seed=0, sample=0)
    assert text.startswith("[offline] The design has a centre of mass high above a narrow support")
    assert text.count(".") == 1 and text.endswith(".")
    assert "uprightness" in text
    low = {"physics": {"total_mass": 6.0, "com_height": 0.1, "support_width": 1.2}}
    assert "low, wide stance" in _answer("critique", OutputKind.SENTENCE, low)


def _exec_reward(code: str, metrics: dict[str, float]) -> tuple[float, dict]:
    namespace: dict[str, object] = {"jp": np, "jax": None}
    exec(compile(code, "<reward>", "exec"), namespace)  # noqa: S102 - code written by our own offline agent
    action, prev = np.array([0.3, -0.2, 0.5]), np.array([0.1, -0.1, 0.4])
    reward, components = namespace["compute_reward"](np.zeros(5), action, prev, 0.05, metrics)  # type: ignore[operator]
    return float(reward), components


def _metric_keys_read(code: str) -> set[str]:
    tree = ast.parse(code)
    return {node.slice.value for node in ast.walk(tree)
            if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == "metrics"
            and isinstance(node.slice, ast.Constant)}


def test_reward_composes_the_motifs_with_listed_keys_only(gateway):
    request = LLMRequest(role="reward", phase="reward", seed=0, sample=2,
                         messages=[{"role": "user", "content": "write the reward"}], output=OutputSpec.for_python(),
                         context={"task": "ant", "metrics_keys": METRICS_KEYS})
    code = gateway.complete(request).unwrap()
    assert "jp.tanh(forward / temp_forward)" in code
    assert _metric_keys_read(code) <= set(METRICS_KEYS)
    assert "forward_reward" in _metric_keys_read(code)
    reward, components = _exec_reward(code, {"forward_reward": 1.2, "up_z": 0.95, "torso_height": 0.6,
                                             "reward_ctrl": -0.1})
    assert math.isfinite(reward)
    assert reward == pytest.approx(sum(float(v) for v in components.values()))
    backward, _ = _exec_reward(code, {"forward_reward": -1.2, "up_z": 0.95, "torso_height": 0.6, "reward_ctrl": 0})
    assert backward < reward


def test_reward_samples_differ_and_all_motifs_appear_across_samples():
    codes = [_answer("reward", OutputKind.PYTHON, {"metrics_keys": METRICS_KEYS}, seed=0, sample=i) for i in range(8)]
    assert len(set(codes)) == 8
    joined = "\n".join(codes)
    for motif in ("jp.exp(-temp_upright", "jp.mean((action - prev_action) ** 2)", "jp.mean(action ** 2)",
                  "jp.maximum(-forward, 0.0)"):
        assert motif in joined


def test_reward_repair_avoids_keys_named_in_the_error():
    feedback = ["KeyError: 'up_z'"]
    code = _answer("reward", OutputKind.PYTHON, {"metrics_keys": METRICS_KEYS, "critique": "it tips over"},
                   seed=0, sample=0, attempt=1, feedback=feedback)
    assert "up_z" not in code and "repair 1" in code
    minimal = _answer("reward", OutputKind.PYTHON, {"metrics_keys": METRICS_KEYS}, attempt=2, feedback=feedback)
    assert _metric_keys_read(minimal.split("```python\n")[1].rstrip("`\n")) == {"forward_reward"}
    assert "p_energy" in minimal and "p_smooth" not in minimal


def test_reward_without_a_forward_metric_breaks_the_contract():
    with pytest.raises(OfflineContextError, match="forward-progress metric.*forward_key"):
        _answer("reward", OutputKind.PYTHON, {"metrics_keys": ["up_z"]})
    with pytest.raises(OfflineContextError, match="forward_key='vx' is not one of metrics_keys"):
        _answer("reward", OutputKind.PYTHON, {"metrics_keys": ["up_z"], "forward_key": "vx"})


@pytest.mark.parametrize(("persona", "context", "phrase"), [
    ("speed", {"metrics": {"forward_velocity": 2.0}, "reference": {"forward_velocity": 1.0}}, "more ground"),
    ("speed", {"metrics": {"forward_velocity": -0.1}}, "no net forward progress"),
    ("stability", {"metrics": {"episode_length": 120, "up_z": 0.5}, "episode_limit": 450}, "before the episode limit"),
    ("stability", {"metrics": {"episode_length": 450, "up_z": 0.97}, "episode_limit": 450}, "survives full episodes"),
    # a smoke evaluation runs full episodes of its own (shorter) limit, no falls: not "terminates early"
    ("stability", {"evaluation": {"episode_length": 64, "max_steps": 64, "fall_rate": 0.0}, "episode_limit": 450},
     "survives full episodes"),
    ("stability", {"evaluation": {"episode_length": 64, "max_steps": 64}, "episode_limit": 450},
     "survives full episodes"),
    ("stability", {"evaluation": {"episode_length": 300, "fall_rate": 0.8}, "episode_limit": 450},
     "before the episode limit"),
    ("stability", {"evaluation": {"episode_length": 420, "fall_rate": 0.2}, "episode_limit": 450},
     "sometimes falls"),
    ("stability", {"metrics": {"episode_length": 450}, "evaluation": {"robustness": 0.4}, "episode_limit": 450},
     "fragile beyond this simulator"),
    ("stability", {"metrics": {"episode_length": 450}, "evaluation": {"robustness": 0.9}, "episode_limit": 450},
     "survives full episodes"),
    ("efficiency", {"metrics": {"energy": 8.0, "distance": 10.0}, "reference": {"energy": 4.0, "distance": 10.0}},
     "more control effort"),
    ("novelty", {"design": ANT_BEST, "parameters": PARAMETERS, "archive": [{"parameters": ANT_DEFAULT}]},
     "structurally distinct"),
    ("novelty", {"design": ANT_BEST, "parameters": PARAMETERS,
                 "archive": [{"parameters": [v + 0.001 for v in ANT_BEST]}]}, "nearly a copy"),
])
def test_judges_observe_from_metrics_without_numbers(gateway, persona, context, phrase):
    request = LLMRequest(role="judge", phase="judge", messages=[{"role": "user", "content": persona}],
                         output=OutputSpec.for_json(JudgeAnswer), context={"persona": persona, **context})
    observation = gateway.complete(request).unwrap().observation
    assert observation.startswith("[offline] ") and phrase in observation
    assert not any(ch.isdigit() for ch in observation)
    assert observation.count(".") == 1


def test_reflection_and_single_agent():
    archive = [{"parameters": ANT_DEFAULT, "score": 10.0, "round": 0}, {"parameters": ANT_BEST, "score": 20.0, "round": 1}]
    text = _answer("reflection", OutputKind.SENTENCE, {"archive": archive, "parameters": PARAMETERS})
    assert text.startswith("[offline] The best score rose in round 1 with changes to hip_y")
    stalled = _answer("reflection", OutputKind.SENTENCE, {"archive": [*archive, {"parameters": ANT_BEST,
                                                                                 "score": 5.0, "round": 2}]})
    assert "has not improved for 1 round(s) since round 1" in stalled
    design = json.loads(_answer("single_agent", OutputKind.JSON, {"parameters": PARAMETERS}))
    assert len(design["parameters"]) == 10
    assert "def compute_reward" in _answer("single_agent", OutputKind.PYTHON, {"metrics_keys": METRICS_KEYS})


def test_context_errors_name_the_key_and_the_rule():
    with pytest.raises(OfflineContextError, match=r"parameters\.0: .*low=1\.0 must be < high=0\.5"):
        _answer("design", OutputKind.JSON, {"parameters": [{"name": "p", "low": 1.0, "high": 0.5}]})
    with pytest.raises(OfflineContextError, match="best has 2 values but the design space has 10 parameters"):
        _answer("design", OutputKind.JSON, {"parameters": PARAMETERS, "best": [0.1, 0.2]})
    with pytest.raises(OfflineContextError, match="physics: Field required"):
        _answer("critique", OutputKind.SENTENCE, {})
    with pytest.raises(OfflineContextError, match="no role 'poet'"):
        _answer("poet", OutputKind.TEXT, {})
    with pytest.raises(OfflineContextError, match="answers json, but the request expects output kind 'python'"):
        _answer("design", OutputKind.PYTHON, {"parameters": PARAMETERS})


def test_offline_calls_are_cached_and_labelled(gateway):
    first = _design(gateway, best=ANT_BEST)
    second = _design(gateway, best=ANT_BEST)
    assert second.cache_hit and second.value == first.value
    changed = _design(gateway, best=ANT_DEFAULT)  # another context is another answer
    assert not changed.cache_hit and changed.value != first.value
    entries = gateway.ledger.entries()
    assert all(e.provider == "offline" and e.offline and e.cost_usd == 0.0 for e in entries)
    assert entries[0].tokens_in > 0 and entries[0].tokens_out > 0


def test_offline_modules_import_only_stdlib_numpy_pydantic_and_the_gateway():
    allowed_third_party = {"numpy", "pydantic"}
    for path in Path(offline_package.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                assert (top in sys.stdlib_module_names or top in allowed_third_party
                        or name.startswith("services.llm_gateway")), f"{path.name} imports {name}"
