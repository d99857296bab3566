"""Reward tables: slots, the union of component keys, lax.switch dispatch per candidate, refusals."""

from __future__ import annotations

import jax
import jax.numpy as jp
import numpy as np
import pytest

from services.trainer_worker.batched.reward_dispatch import RewardTable, component_keys, slot_of
from services.trainer_worker.errors import CandidateRejected
from shared.rewards.compile import compile_reward, split_reward

PAPER_KEYS = ("bounce", "ctrl", "forward", "height", "lateral", "quat", "smooth", "spin", "upright", "upright_bonus")


def _table(ant, *sources):
    return RewardTable(ant, [slot_of(s, compile_reward(s)) for s in sources])


def test_slots_are_distinct_programs_ordered_by_hash(ant, reward_sources):
    stock, paper = reward_sources["stock"], reward_sources["paper"]
    a, b = _table(ant, stock, paper, stock), _table(ant, paper, stock)
    assert a.shas == b.shas == tuple(sorted({slot_of(stock, None).sha256, slot_of(paper, None).sha256}))
    assert a.union == tuple(sorted({"ctrl", "forward", "healthy", *PAPER_KEYS}))
    assert a.keys_of(a.index(slot_of(stock, None).sha256)) == ("ctrl", "forward", "healthy")
    assert a.keys_of(a.index(slot_of(paper, None).sha256)) == PAPER_KEYS
    with pytest.raises(KeyError, match="not in this table"):
        a.index("0" * 64)


def test_switch_gives_each_candidate_its_own_program(ant, reward_sources):
    stock, paper = reward_sources["stock"], reward_sources["paper"]
    table = _table(ant, stock, paper)
    fns = {slot_of(s, None).sha256: compile_reward(s) for s in (stock, paper)}
    order = [slot_of(s, None).sha256 for s in (stock, paper, paper, stock)]
    index = jp.asarray([table.index(sha) for sha in order], dtype=jp.int32)
    k = len(order)
    rng = np.random.default_rng(0)

    def f32(*shape):
        return jp.asarray(rng.standard_normal((k, *shape)), dtype=jp.float32)

    obs, action, prev = f32(ant.obs_size), f32(ant.action_size), f32(ant.action_size)
    metrics = {m.name: f32(*m.shape) for m in ant.metric_specs}
    dt = jp.full((k,), 0.1, jp.float32)

    def dispatched(i, o, a, p, d, m):
        return table.dispatcher(i)(o, a, p, d, m)

    reward, components = jax.jit(jax.vmap(dispatched))(index, obs, action, prev, dt, metrics)
    assert set(components) == set(table.union)
    for c, sha in enumerate(order):
        one = jax.tree_util.tree_map(lambda x, c=c: x[c], (obs, action, prev, dt, metrics))
        want_reward, want = split_reward(fns[sha](*one))
        np.testing.assert_allclose(float(reward[c]), float(want_reward), rtol=1e-6)
        for key in table.union:  # own components exact, the others padded with 0.0
            expected = float(want[key]) if key in want else 0.0
            np.testing.assert_allclose(float(components[key][c]), expected, rtol=1e-6, atol=1e-7)


def test_a_program_that_does_not_trace_is_rejected(ant, reward_sources):
    missing = "def compute_reward(obs, action, prev_action, dt, metrics):\n    return metrics['no_such_key']\n"
    with pytest.raises(CandidateRejected) as info:
        component_keys(ant, compile_reward(missing))
    assert info.value.part == "reward" and "no_such_key" in info.value.message
    vector = "def compute_reward(obs, action, prev_action, dt, metrics):\n    return action, {'a': action}\n"
    with pytest.raises(CandidateRejected, match="non-scalar values for reward, a"):
        component_keys(ant, compile_reward(vector))
