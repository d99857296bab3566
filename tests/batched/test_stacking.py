"""Stacking designs: which metadata differs per task, refusal of structural differences, and a stacked
step that equals each design stepped in its own environment."""

from __future__ import annotations

import jax
import jax.numpy as jp
import numpy as np
import pytest

from services.trainer_worker.batched.candidate_env import candidate_env, template_env
from services.trainer_worker.batched.reward_dispatch import RewardTable, slot_of
from services.trainer_worker.batched.stacking import (
    StructureMismatch,
    common_structure,
    initial_pose,
    load_system,
    stack_designs,
    stack_systems,
    structural_differences,
)
from shared.envs import CoDesignEnv
from shared.rewards.compile import compile_reward
from shared.tasks import TASK_NAMES, get_task

DESIGN_DEPENDENT = {"key_qpos", "mj_model", "_impl.geom_rbound_hfield"}


@pytest.mark.parametrize("name", TASK_NAMES)
def test_designs_of_a_task_differ_only_in_design_dependent_metadata(name):
    task = get_task(name)
    ds = task.design_space
    template = template_env(name).sys
    default, best = load_system(ds.to_xml(ds.default)), load_system(ds.to_xml(task.published_best))
    differences = set(structural_differences(best, template))
    # Measured (DESIGN.md §6): bounding radii always differ, the keyframe wherever the start height does.
    assert {"_impl.geom_rbound_hfield", "mj_model"} <= differences <= DESIGN_DEPENDENT
    assert set(structural_differences(default, template)) == {"mj_model"}  # another MjModel object only

    made_common = common_structure([default, best], template)
    assert all(structural_differences(s, template) == [] for s in made_common)
    stacked = stack_systems(made_common)
    for leaf, a, b in zip(jax.tree_util.tree_leaves(stacked), jax.tree_util.tree_leaves(default),
                          jax.tree_util.tree_leaves(best), strict=True):
        np.testing.assert_array_equal(np.asarray(leaf[0]), np.asarray(a))
        np.testing.assert_array_equal(np.asarray(leaf[1]), np.asarray(b))


def test_a_structural_difference_is_refused_with_its_field(ant):
    xml = ant.design_space.to_xml(ant.design_space.default).replace('condim="3"', 'condim="1"')
    with pytest.raises(StructureMismatch) as info:
        common_structure([load_system(xml)], template_env("ant").sys)
    assert "geom_condim" in info.value.fields and info.value.candidate == 0
    assert "geom_condim" in str(info.value)


def test_initial_pose_is_the_environments_start(ant, ant_designs):
    for params in ant_designs:
        xml = ant.design_space.to_xml(params)
        np.testing.assert_array_equal(np.asarray(initial_pose(load_system(xml))),
                                      np.asarray(CoDesignEnv(ant, xml)._init_q))


def test_with_model_is_a_copy_with_another_design_and_reward(ant, ant_designs, reward_sources):
    template = template_env("ant")
    sys = load_system(ant.design_space.to_xml(ant_designs[1]))
    reward_fn = compile_reward(reward_sources["paper"])
    before = (template.sys, template._init_q, template._reward_fn)
    env = template.with_model(sys, initial_pose(sys), reward_fn)
    assert env is not template and env.sys is sys and env._reward_fn is reward_fn
    np.testing.assert_array_equal(np.asarray(env._init_q), np.asarray(initial_pose(sys)))
    assert (template.sys, template._init_q, template._reward_fn) == before  # the template is untouched
    assert env.task is template.task and env.dt == template.dt and env.action_size == template.action_size
    kept = template.with_model(sys)  # None keeps the env's own pose and reward
    assert kept.sys is sys and kept._init_q is template._init_q and kept._reward_fn is template._reward_fn


@pytest.mark.slow
def test_stacked_step_equals_each_design_in_its_own_environment(ant, ant_designs, reward_sources):
    """Two designs with two reward programs, stepped under vmap through one candidate view (4 episodes
    each); the second (not the template's design, not the first reward slot) against its own
    CoDesignEnv (its model and reward compiled in as constants).

    Float32 rounding differs between a traced and a constant model (XLA folds constants) by ~1e-8 per
    step; the one-iteration Newton solver of the ant turns such differences into diverging trajectories
    within a few steps of full random actions (measured: 0.1 m after 4 steps for the published best
    design), so two steps are compared: that is the step function, not the chaos of the task.
    """
    xmls = [ant.design_space.to_xml(p) for p in ant_designs[:2]]
    sources = [reward_sources["stock"], reward_sources["paper"]]
    template = template_env("ant")
    stacked = stack_designs(xmls, template.sys)
    table = RewardTable(ant, [slot_of(s, compile_reward(s)) for s in sources])
    index = jp.asarray([table.index(slot_of(s, None).sha256) for s in sources], dtype=jp.int32)
    alone = CoDesignEnv(ant, xmls[1], compile_reward(sources[1]))
    episodes, steps = 4, 2
    keys = jax.random.split(jax.random.PRNGKey(3), (2, episodes))

    def rollout(env, key):
        state = env.reset(key)

        def body(state, k):
            state = env.step(state, jax.random.uniform(k, (env.action_size,), minval=-1.0, maxval=1.0))
            return state, (state.pipeline_state.x.pos[0], state.obs, state.reward, state.metrics["distance_2d"])

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    def batched(sys, init_q, idx, keys):
        env = candidate_env(template, sys, init_q, table.dispatcher(idx))
        return jax.vmap(lambda k: rollout(env, k))(keys)

    @jax.jit
    def both(sys, init_q, idx, keys):
        return jax.vmap(batched)(sys, init_q, idx, keys), jax.vmap(lambda k: rollout(alone, k))(keys[1])

    together, separate = both(stacked.sys, stacked.init_q, index, keys)
    for got, want in zip(together, separate, strict=True):
        np.testing.assert_allclose(np.asarray(got[1]), np.asarray(want), rtol=1e-5, atol=1e-5)
    # Each candidate got its own reward program (the stock one pays a healthy bonus of 1 per step).
    assert not np.allclose(np.asarray(together[2][0]), np.asarray(together[2][1]), atol=0.1)
