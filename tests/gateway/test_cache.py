"""The persistent response cache: keys, hits and misses, distinct samples, resume, cache-only replay."""

from __future__ import annotations

import sqlite3

import pytest

from services.llm_gateway import (
    CacheMissError,
    DecodingParams,
    Gateway,
    InMemoryLedger,
    LLMRequest,
    Message,
    Outcome,
    OutputSpec,
    ResponseCache,
)
from services.llm_gateway.cache import cache_key, cache_payload
from services.llm_gateway.transport import ProviderAnswer

PROMPT = [{"role": "user", "content": "Write reward variant for design 2."}]


def _key(**overrides: object) -> str:
    values: dict[str, object] = dict(model="openai/gpt-5.2", messages=[Message(**PROMPT[0])],
                                     decoding=DecodingParams(temperature=1.0), sample=0, seed=3, round=1,
                                     phase="reward", role="reward", index=2, output_kind="python",
                                     context={"a": 1})
    values.update(overrides)
    return cache_key(cache_payload(**values))  # type: ignore[arg-type]


def test_key_covers_model_messages_decoding_sample_seed_and_place_in_the_run():
    base = _key()
    assert base == _key()
    variants = [_key(sample=1), _key(model="openai/gpt-4o"), _key(seed=4), _key(round=2), _key(index=3),
                _key(phase="synthesis"), _key(role="critique"), _key(decoding=DecodingParams(temperature=0.5)),
                _key(messages=[Message(role="user", content="other")])]
    assert len({base, *variants}) == 1 + len(variants)


def test_key_ignores_context_for_real_models_but_not_for_offline():
    assert _key(context={"a": 1}) == _key(context={"a": 2}, output_kind="text")
    assert _key(model="offline", context={"a": 1}) != _key(model="offline", context={"a": 2})
    assert _key(model="offline", output_kind="json") != _key(model="offline", output_kind="text")


def test_cache_file_is_wal_and_survives_reopening(tmp_path):
    path = tmp_path / "sub" / "cache.sqlite"
    cache = ResponseCache(path)
    assert cache.journal_mode == "wal"
    answer = ProviderAnswer(text="hello", model="openai/x", tokens_in=3, tokens_out=1, cost_usd=0.01)
    cache.put("k1", {"model": "openai/x", "sample": 0}, answer, role="judge")
    cache.put("k1", {"model": "openai/x", "sample": 0}, ProviderAnswer(text="other", model="openai/x"), role="judge")
    cache.close()
    reopened = ResponseCache(path)
    assert reopened.get("k1") == answer  # the first answer stored under a key is kept
    assert reopened.get("missing") is None and len(reopened) == 1
    reopened.close()
    mode = sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


def test_repeat_is_a_free_cache_hit(fake_llm, make_gateway):
    fake_llm.script(fake_llm.ok("The hips are narrow.", prompt_tokens=40, completion_tokens=6))
    gateway = make_gateway(model="openai/gpt-4o-mini")
    request = LLMRequest(role="critique", messages=PROMPT)
    first = gateway.complete(request)
    second = gateway.complete(request)

    assert len(fake_llm.hits) == 1
    assert second.value == first.value == "The hips are narrow."
    assert not first.cache_hit and second.cache_hit
    assert first.cost_usd > 0 and second.cost_usd == 0.0
    hit_entry = gateway.ledger.entries()[1]
    assert (hit_entry.cache_hit, hit_entry.outcome, hit_entry.tokens_in, hit_entry.cost_usd) == (True, Outcome.OK, 40, 0.0)
    assert hit_entry.cache_key == first.attempts[0].cache_key


def test_distinct_samples_stay_distinct_and_replay_in_order(fake_llm, make_gateway, make_settings):
    fake_llm.script(*[fake_llm.ok(f"reward variant {i}") for i in range(4)])
    settings = make_settings()
    requests = [LLMRequest(role="reward", messages=PROMPT, sample=i, output=OutputSpec.for_text()) for i in range(4)]
    first = make_gateway(settings=settings)
    answers = [first.complete(r).value for r in requests]
    assert len(fake_llm.hits) == 4 and len(set(answers)) == 4
    first.close()

    resumed = Gateway(settings, ledger=InMemoryLedger())  # a resumed run: new process, same cache file
    replayed = [resumed.complete(r) for r in reversed(requests)]
    assert len(fake_llm.hits) == 4
    assert [r.value for r in reversed(replayed)] == answers
    assert all(r.cache_hit for r in replayed)
    resumed.close()


def test_repairs_are_replayed_from_the_cache(fake_llm, make_gateway, make_settings):
    fake_llm.script(fake_llm.ok("not json"), fake_llm.ok('{"observation": "Stable."}'))
    settings = make_settings()
    request = LLMRequest(role="judge", messages=PROMPT, output=OutputSpec.for_json())
    first = make_gateway(settings=settings).complete(request)
    replay = make_gateway(settings=settings.model_copy(update={"llm": settings.llm.model_copy(
        update={"cache_mode": "cache_only"})}))
    again = replay.complete(request)
    assert len(fake_llm.hits) == 2
    assert again.value == first.value == {"observation": "Stable."}
    assert [a.text for a in again.attempts] == ["not json", '{"observation": "Stable."}']


def test_cache_only_miss_fails_loudly_without_calling(fake_llm, make_gateway):
    gateway = make_gateway(cache_mode="cache_only")
    request = LLMRequest(role="judge", phase="judge", messages=PROMPT, run_id="run-7", round=2, sample=1)
    with pytest.raises(CacheMissError) as caught:
        gateway.complete(request)
    error = caught.value
    assert fake_llm.hits == []
    assert (error.role, error.run_id, error.round, error.sample) == ("judge", "run-7", 2, 1)
    assert len(error.key) == 64 and error.key in str(error) and "'judge'" in str(error)
    (entry,) = gateway.ledger.entries()
    assert entry.outcome is Outcome.CACHE_MISS and entry.cache_key == error.key


def test_cache_off_calls_every_time(fake_llm, make_gateway, tmp_path):
    fake_llm.script(fake_llm.ok("a"), fake_llm.ok("b"))
    gateway = make_gateway(cache_mode="off")
    request = LLMRequest(role="critique", messages=PROMPT)
    assert [gateway.complete(request).value for _ in range(2)] == ["a", "b"]
    assert gateway.cache is None and not (tmp_path / "cache.sqlite").exists()


def test_same_prompt_in_another_round_or_seed_is_a_new_answer(fake_llm, make_gateway):
    """A zero-shot baseline asks the same prompt every round: the rounds must not replay each other."""
    fake_llm.script(*[fake_llm.ok(f"answer {i}") for i in range(3)])
    gateway = make_gateway()
    answers = [gateway.complete(LLMRequest(role="reward", messages=PROMPT, round=r, seed=s)).value
               for r, s in [(0, 0), (1, 0), (0, 1), (1, 0)]]
    assert answers == ["answer 0", "answer 1", "answer 2", "answer 1"]
    assert len(fake_llm.hits) == 3


def test_offline_context_arrays_are_keyed_by_their_full_contents():
    import numpy as np

    big = np.zeros(2000)
    other = big.copy()
    other[1000] = 1.0  # str() of both arrays is the same elided "[0. 0. 0. ... 0. 0. 0.]"
    assert str(big) == str(other)
    assert _key(model="offline", context={"archive": big}) != _key(model="offline", context={"archive": other})
