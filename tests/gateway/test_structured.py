"""Extraction and validation rules of structured.py, and the retry arithmetic of retry.py."""

from __future__ import annotations

import random
from email.utils import formatdate

import pytest
from pydantic import BaseModel, ValidationError

from services.llm_gateway import OutputSpec, RetrySettings
from services.llm_gateway.retry import backoff_delay, parse_retry_after
from services.llm_gateway.structured import evaluate, parse_json, parse_python, render_repair


class Observation(BaseModel):
    observation: str | None


@pytest.mark.parametrize("text", [
    '{"observation": "Stable gait."}',
    'Sure! Here is the JSON:\n```json\n{"observation": "Stable gait."}\n```\nHope it helps.',
    'Answer: {"observation": "Stable gait."} -- done',
    '```\n{"observation": "Stable gait."}\n```',
])
def test_json_is_found_in_common_wrappings(text):
    parsed = parse_json(text, Observation)
    assert parsed.errors == [] and parsed.value == Observation(observation="Stable gait.")


@pytest.mark.parametrize(("text", "error"), [
    ("", "the answer is empty; expected one JSON object"),
    ('[1, 2]', "expected a JSON object ({...}), got a JSON list: [1, 2]"),
    ('{"observation": "a",}', "the answer is not valid JSON: "),
    ('```json\n{"a": 1}\n```\n```json\n{"a": 2}\n```', "expected one JSON object, found 2 fenced blocks"),
])
def test_json_errors(text, error):
    assert parse_json(text, None).errors[0].startswith(error)


def test_null_observation_is_allowed_by_schema():
    assert parse_json('{"observation": null}', Observation).value == Observation(observation=None)


def test_python_block_rules():
    code = "```python\ndef f(x):\n    return x\n```"
    assert parse_python(code).value == "def f(x):\n    return x\n"
    assert parse_python("text\n```\ny = 2\n```").value == "y = 2\n"  # one untagged block is accepted
    assert parse_python("```python\na=1\n```\n```python\nb=2\n```").errors == [
        "expected exactly one ```python fenced block; the answer has 2"]
    assert parse_python("```python\ndef f(:\n```").errors[0].startswith(
        "SyntaxError in the ```python block at line 1, column 7: invalid syntax")
    assert parse_python("```python\ndef f():\n    return 1").errors == [
        "the ```python block is not closed (was the answer cut off by max_tokens?)"]


def test_validators_run_after_extraction_in_order():
    seen: list[str] = []

    def first(value: dict) -> list[str]:
        seen.append("first")
        return ["p1 must be < p2"] if value["p1"] >= value["p2"] else []

    def second(value: dict) -> None:
        seen.append("second")

    spec = OutputSpec.for_json(validators=[first, second])
    assert evaluate('{"p1": 2, "p2": 1}', spec).errors == ["p1 must be < p2"]
    assert evaluate('{"p1": 1, "p2": 2}', spec).value == {"p1": 1, "p2": 2}
    assert evaluate("not json", spec).errors[0].startswith("the answer is not valid JSON")
    assert seen == ["first", "second", "first", "second"]  # not run on an answer that did not parse


def test_validator_with_wrong_return_type_is_a_caller_bug():
    spec = OutputSpec.for_text(validators=[lambda value: "a bare string"])
    with pytest.raises(TypeError, match="must return a list of error strings or None"):
        evaluate("hello", spec)


def test_repair_template_rules():
    assert render_repair("Error:\n{error}\nJSON like {\"a\": 1}", ["e1", "e2"]) == 'Error:\ne1\ne2\nJSON like {"a": 1}'
    with pytest.raises(ValidationError, match="placeholder '{error}'"):
        OutputSpec.for_python(repair_template="## Error\n{traceback_msg}")
    with pytest.raises(ValidationError, match="schema is only used with kind='json'"):
        OutputSpec(kind="python", schema=Observation)


def test_backoff_grows_exponentially_and_is_capped():
    policy = RetrySettings(base_delay_s=1.0, max_delay_s=5.0, jitter=0.0)
    rng = random.Random(0)
    assert [backoff_delay(i, policy, rng) for i in range(5)] == [1.0, 2.0, 4.0, 5.0, 5.0]


def test_jitter_stays_within_its_fraction():
    policy = RetrySettings(base_delay_s=1.0, max_delay_s=60.0, jitter=0.5)
    rng = random.Random(1)
    delays = [backoff_delay(2, policy, rng) for _ in range(200)]
    assert all(2.0 <= d <= 4.0 for d in delays)
    assert max(delays) - min(delays) > 1.0  # actually random


def test_retry_after_is_a_floor_and_capped():
    policy = RetrySettings(base_delay_s=0.01, max_delay_s=1.0, jitter=0.2, max_retry_after_s=30.0)
    rng = random.Random(2)
    delay = backoff_delay(0, policy, rng, retry_after_s=3.0)
    assert 3.0 <= delay <= 3.0 + 0.2 * 0.01
    assert backoff_delay(0, policy, rng, retry_after_s=600.0) <= 30.0 + 0.002


def test_parse_retry_after_forms():
    assert parse_retry_after({"Retry-After": "2.5"}) == 2.5
    assert parse_retry_after({"retry-after-ms": "250", "retry-after": "9"}) == 0.25
    assert parse_retry_after({"retry-after": formatdate(1_000_030.0, usegmt=True)}, now=1_000_000.0) == 30.0
    assert parse_retry_after({"retry-after": "soon"}) is None
    assert parse_retry_after(None) is None
