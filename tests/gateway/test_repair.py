"""Structured output and the repair loop over HTTP: the exact error goes back to the model."""

from __future__ import annotations

import pytest
from pydantic import BaseModel, Field

from services.llm_gateway import InvalidOutputError, LLMRequest, Outcome, OutputSpec

EXECUTION_ERROR_TEMPLATE = (
    "## Error\n"
    "Executing the reward function code above produced this exact error:\n\n"
    "{error}\n\n"
    "## Output Format\n"
    "Keep code within a single ```python``` fence."
)


class DesignAnswer(BaseModel):
    parameters: list[float] = Field(min_length=3, max_length=3)
    description: str


GOOD_DESIGN = '{"parameters": [0.25, 0.2, 0.4], "description": "wider stance"}'


def _design_request(**kwargs: object) -> LLMRequest:
    return LLMRequest(role="design", phase="thesis", messages=[
        {"role": "system", "content": "You design robots."}, {"role": "user", "content": "Propose a design."}],
        output=OutputSpec.for_json(DesignAnswer), **kwargs)


def test_malformed_json_is_repaired_with_the_exact_error(fake_llm, make_gateway):
    malformed = 'Here it is: {"parameters": [0.25, 0.2,], "description": "x"}'
    fake_llm.script(fake_llm.ok(malformed, prompt_tokens=100, completion_tokens=20),
                    fake_llm.ok(GOOD_DESIGN, prompt_tokens=150, completion_tokens=25))
    gateway = make_gateway()
    result = gateway.complete(_design_request())

    assert result.ok
    assert isinstance(result.value, DesignAnswer) and result.value.parameters == [0.25, 0.2, 0.4]
    assert len(fake_llm.hits) == 2
    first_error = result.attempts[0].errors
    assert len(first_error) == 1 and first_error[0].startswith("the answer is not valid JSON: ")
    repair_turns = fake_llm.hits[1].messages
    assert repair_turns[:2] == fake_llm.hits[0].messages
    assert repair_turns[2] == {"role": "assistant", "content": malformed}
    assert repair_turns[3]["role"] == "user" and first_error[0] in repair_turns[3]["content"]
    assert [a.attempt for a in result.attempts] == [0, 1]
    assert (result.tokens_in, result.tokens_out, result.repairs) == (250, 45, 1)
    entries = gateway.ledger.entries()
    assert [(e.attempt, e.outcome) for e in entries] == [(0, Outcome.INVALID), (1, Outcome.OK)]
    assert entries[0].error == first_error[0] and entries[0].response_text == malformed


def test_schema_errors_name_field_and_value(fake_llm, make_gateway):
    fake_llm.script(fake_llm.ok('{"parameters": [0.25, "wide", 0.4]}'), fake_llm.ok(GOOD_DESIGN))
    result = make_gateway().complete(_design_request())
    assert result.ok
    errors = result.attempts[0].errors
    assert "parameters.1: Input should be a valid number, unable to parse string as a number (got 'wide')" in errors
    assert "description: field required" in errors
    assert "\n".join(errors) in fake_llm.hits[1].messages[-1]["content"]


def test_domain_validator_drives_repair_with_caller_template(fake_llm, make_gateway):
    bad_code = ("```python\ndef compute_reward(obs, action, prev_action, dt, metrics):\n"
                "    return metrics['x_velocity'], {}\n```")
    good_code = ("```python\ndef compute_reward(obs, action, prev_action, dt, metrics):\n"
                 "    return metrics['forward_reward'], {}\n```")
    checked: list[str] = []

    def reward_check(code: str) -> list[str] | None:
        checked.append(code)
        if "x_velocity" in code:
            return ["KeyError: 'x_velocity' (metrics has: forward_reward, up_z)"]
        return None

    fake_llm.script(fake_llm.ok(bad_code), fake_llm.ok(good_code))
    gateway = make_gateway()
    request = LLMRequest(role="reward", phase="reward", messages=[{"role": "user", "content": "write a reward"}],
                         output=OutputSpec.for_python(validators=[reward_check],
                                                      repair_template=EXECUTION_ERROR_TEMPLATE))
    result = gateway.complete(request)

    assert result.ok and "forward_reward" in result.value and result.value.startswith("def compute_reward")
    assert len(checked) == 2
    expected_turn = EXECUTION_ERROR_TEMPLATE.replace("{error}", "KeyError: 'x_velocity' (metrics has: forward_reward, up_z)")
    assert fake_llm.hits[1].messages[-1] == {"role": "user", "content": expected_turn}
    assert fake_llm.hits[1].messages[-2] == {"role": "assistant", "content": bad_code}


def test_repairs_stop_after_the_limit_and_the_result_says_why(fake_llm, make_gateway):
    fake_llm.script(*[fake_llm.ok("no code here, sorry")] * 4)
    gateway = make_gateway()
    request = LLMRequest(role="reward", messages=[{"role": "user", "content": "write a reward"}],
                         output=OutputSpec.for_python())
    result = gateway.complete(request)

    assert not result.ok and result.value is None
    assert len(fake_llm.hits) == 3  # one answer + the default 2 repairs
    assert len(result.attempts) == 3
    assert result.errors == ["expected exactly one ```python fenced block; the answer has none"]
    assert [e.outcome for e in gateway.ledger.entries()] == [Outcome.INVALID] * 3
    assert len(fake_llm.hits[2].messages) == 5  # prompt + 2 × (answer, error)
    with pytest.raises(InvalidOutputError, match="'reward' answer stayed invalid after 3 attempt"):
        result.unwrap()
    totals = gateway.summary()["adhoc"].total
    assert (totals.calls, totals.repairs, totals.invalid_final) == (3, 2, 1)


def test_max_repairs_per_request(fake_llm, make_gateway):
    fake_llm.script(fake_llm.ok("nope"), fake_llm.ok("nope"))
    request = LLMRequest(role="reward", messages=[{"role": "user", "content": "x"}],
                         output=OutputSpec.for_python(), max_repairs=0)
    result = make_gateway().complete(request)
    assert not result.ok and len(fake_llm.hits) == 1


def test_sentence_and_text_outputs(fake_llm, make_gateway):
    fake_llm.script(fake_llm.ok('  "The long shins\n make the gait bouncy."  '), fake_llm.ok("```python\nx=1\n```"),
                    fake_llm.ok("The torso is heavy."))
    gateway = make_gateway()
    first = gateway.complete(LLMRequest(role="critique", messages=[{"role": "user", "content": "a"}],
                                        output=OutputSpec.for_sentence()))
    assert first.value == "The long shins make the gait bouncy."
    second = gateway.complete(LLMRequest(role="critique", messages=[{"role": "user", "content": "b"}],
                                         output=OutputSpec.for_sentence()))
    assert second.ok and second.attempts[0].errors == ["expected one plain sentence, got a fenced code block"]
    assert second.value == "The torso is heavy."
