"""The agents' requests: the paper's prompts filled from the task, plus the offline agents' context.

Pure construction of `LLMRequest`s — no I/O. Each builder returns the request the gateway sends;
the validators plugged into its `OutputSpec` are the paper's self-repair loop (a design's
validation errors, a reward program's check report).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Annotated

from pydantic import BaseModel, StringConstraints, field_validator

from services.llm_gateway import LLMRequest, Message, OutputSpec
from services.orchestrator.engine.prompt_templates import judge_personas, render, task_text
from shared.rewards.contract import contract_text
from shared.stability import validate_design
from shared.tasks.base import Task


class DesignAnswer(BaseModel):
    parameters: list[float]
    description: str = ""

    @field_validator("description", mode="before")
    @classmethod
    def _text(cls, value: object) -> str:
        return "" if value is None else str(value)


class JudgeAnswer(BaseModel):
    # Required: an object without it (a small model's echo of the metrics) is an invalid answer, counted as
    # replaced in the ledger, not a valid one that silently says nothing.
    observation: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1)]


def parameters_text(task: Task) -> str:
    lines = []
    for p, d in zip(task.design_space.parameters, task.design_space.default, strict=True):
        lines.append(f"- `{p.name}`: {p.meaning} ({p.unit}; bounds [{p.low:g}, {p.high:g}]; stock {d:g})")
    return "\n".join(lines)


def design_validator(task: Task, physics: str | None = None) -> Callable[[DesignAnswer], list[str] | None]:
    """The design agent's validator: the design space's rules, then the stability screen under the run's
    physics (shared.stability), so an unstable body is sent back for repair like any invalid one."""
    def check(answer: DesignAnswer) -> list[str] | None:
        issues = validate_design(task, answer.parameters, physics)
        return [f"{i.param} = {i.value}: {i.message} [rule {i.rule}]" for i in issues] or None

    return check


def parameter_context(task: Task) -> list[dict]:
    return [{"name": p.name, "low": p.low, "high": p.high, "default": d}
            for p, d in zip(task.design_space.parameters, task.design_space.default, strict=True)]


class RequestFactory:
    """Builds every agent request of one run (task, seed, model and run id fixed)."""

    def __init__(self, task: Task, run_id: str, seed: int, model: str, design_repairs: int = 2,
                 reward_repairs: int = 2, reward_validator: Callable[[str], list[str] | None] | None = None,
                 physics: str | None = None):
        self.task = task
        self.physics = physics
        self.run_id = run_id
        self.seed = seed
        self.model = model
        self.design_repairs = design_repairs
        self.reward_repairs = reward_repairs
        self.reward_validator = reward_validator

    def _request(self, role: str, phase: str, round_index: int, index: int, sample: int, system: str, user: str,
                 output: OutputSpec, context: dict, max_repairs: int = 0) -> LLMRequest:
        # The sample number is unique across rounds, so agents that sample (the offline ones, or a
        # provider honouring a seed) give each round fresh answers to an unchanged prompt.
        return LLMRequest(role=role, phase=phase, run_id=self.run_id, round=round_index, index=index,
                          sample=round_index * 1000 + sample, seed=self.seed, model=self.model, max_repairs=max_repairs,
                          messages=[Message(role="system", content=system), Message(role="user", content=user)],
                          output=output, context={"task": self.task.name, "seed": self.seed, **context})

    # ---- design agent -----------------------------------------------------------------------
    def _design_system(self) -> str:
        t = self.task
        return render("design_system", task_description=t.description, environment=task_text(t.name, "environment"),
                      parameter_count=t.design_space.size, parameters=parameters_text(t),
                      constraints=task_text(t.name, "constraints"))

    def _design_user(self) -> str:
        t = self.task
        return render("design_user", task_description=t.description, masked_xml=task_text(t.name, "masked"),
                      parameter_count=t.design_space.size)

    def _design_output(self) -> OutputSpec:
        repair = render("design_repair", errors="{error}")
        return OutputSpec.for_json(DesignAnswer, validators=[design_validator(self.task, self.physics)], repair_template=repair)

    def thesis(self, round_index: int, index: int, feedback: str | None, best: list[float] | None,
               best_score: float | None, archive: list[dict], role: str = "design") -> LLMRequest:
        context_text = feedback if feedback else render("design_no_context")
        user = self._design_user() + "\n\n" + render("design_thesis", round_idx=round_index, feedback_context=context_text)
        context = {"parameters": parameter_context(self.task), "archive": archive, "phase": "thesis"}
        if best is not None:
            context.update(best=best, best_score=best_score)
        return self._request(role, "thesis", round_index, index, index, self._design_system(), user,
                             self._design_output(), context, self.design_repairs)

    def synthesis(self, round_index: int, index: int, thesis: list[float], thesis_description: str, critique: str,
                  best: list[float] | None, best_score: float | None, archive: list[dict]) -> LLMRequest:
        thesis_json = json.dumps({"parameters": thesis, "description": thesis_description})
        user = self._design_user() + "\n\n" + render("design_synthesis", thesis_json=thesis_json,
                                                     critique_text=critique or "(none)",
                                                     task_description=self.task.description)
        context = {"parameters": parameter_context(self.task), "archive": archive, "phase": "synthesis",
                   "thesis": thesis, "critique": critique}
        if best is not None:
            context.update(best=best, best_score=best_score)
        return self._request("design", "synthesis", round_index, index, index, self._design_system(), user,
                             self._design_output(), context, self.design_repairs)

    # ---- control agent ----------------------------------------------------------------------
    def _control_system(self, addition: str) -> str:
        signature = render("reward_signature")
        return render("control_system", task_reward_signature_string=signature) + "\n\n" + addition

    def _control_user(self, params: list[float]) -> str:
        design = json.dumps(dict(zip(self.task.design_space.names, params, strict=True)))
        return (render("control_user", task_obs_code_string=contract_text(self.task),
                       task_description=self.task.description)
                + f"\n\n## Robot Design (parameters)\n{design}")

    def critique(self, round_index: int, index: int, phase: str, params: list[float], physics: dict,
                 reference_physics: dict) -> LLMRequest:
        system = self._control_system(render("critique_system_addition"))
        user = self._control_user(params) + "\n\n" + render("critique_user_addition")
        context = {"physics": physics, "reference_physics": reference_physics, "design": params}
        return self._request("critique", phase, round_index, index, index, system, user, OutputSpec.for_sentence(),
                             context)

    def reward(self, round_index: int, design_index: int, sample: int, params: list[float], critique: str,
               feedback: str | None, role: str = "reward") -> LLMRequest:
        system = self._control_system(render("reward_system_addition"))
        user = (self._control_user(params) + "\n\n" + render("reward_user_addition", critique_summary=critique or "(none)")
                + "\n\n" + render("control_output_tips"))
        if feedback:
            user += "\n\n## Feedback From Previous Rounds\n" + feedback
        validators = [self.reward_validator] if self.reward_validator else []
        output = OutputSpec.for_python(validators=validators,
                                       repair_template=render("reward_repair", traceback_msg="{error}"))
        context = {"metrics_keys": list(self.task.metrics_keys), "critique": critique}
        if "up_z" not in self.task.metrics_keys and "uprightness" in self.task.metrics_keys:
            context["upright_key"] = "uprightness"
        index = design_index * 1000 + sample  # distinct ledger/cache slot per (design, sample)
        return self._request(role, "reward", round_index, index, sample, system, user, output, context,
                             self.reward_repairs)

    # ---- judges -----------------------------------------------------------------------------
    def judge(self, round_index: int, persona: str, params: list[float], training_metrics: dict,
              evaluation_metrics: dict, archive_designs: list[list[float]], reference: dict | None) -> LLMRequest:
        spec = judge_personas()[persona]
        evaluation_metrics = judge_evaluation(persona, evaluation_metrics)
        focus = spec["focus"]
        if "robustness_focus" in spec and "robust_s_p10" in evaluation_metrics:
            focus += ", " + spec["robustness_focus"]  # prompt revision v1.1 (prompts/HISTORY.md)
        system = render("judge_system", persona_system=spec["system"], evaluation_focus=focus)
        design: dict = {"parameters": dict(zip(self.task.design_space.names, params, strict=True))}
        if persona == "novelty":  # the novelty judge must see what the archive already holds
            design["archive_designs"] = archive_designs
        user = render("judge_user", round_index=round_index, persona_name=spec["name"],
                      design_parameters_json=json.dumps(design), training_metrics_json=json.dumps(training_metrics),
                      evaluation_metrics_json=json.dumps(evaluation_metrics))
        context = {"persona": persona, "metrics": training_metrics, "evaluation": evaluation_metrics,
                   "episode_limit": self.task.episode_length, "design": params,
                   "parameters": parameter_context(self.task),
                   "archive": [{"parameters": d} for d in archive_designs]}
        if reference:
            context["reference"] = reference
        index = list(judge_personas()).index(persona)
        return self._request("judge", "judge", round_index, index, 0, system, user, OutputSpec.for_json(JudgeAnswer),
                             context)


# The robustness figures a judge may see (services/orchestrator/trainers.robustness_metrics): the stability
# judge sees the summary ones; the other judges, as in the paper, see none.
ROBUSTNESS_SUMMARY = ("robust_s_mean", "robust_s_p10", "robustness")
ROBUSTNESS_JUDGE = "stability"


def judge_evaluation(persona: str, evaluation_metrics: dict) -> dict:
    """The evaluation metrics judge `persona` is shown (prompt revision v1.1, prompts/HISTORY.md)."""
    shown = {k: v for k, v in evaluation_metrics.items() if not k.startswith("robust")}
    if persona == ROBUSTNESS_JUDGE:
        shown.update({k: evaluation_metrics[k] for k in ROBUSTNESS_SUMMARY if k in evaluation_metrics})
    return shown
