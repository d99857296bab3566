"""Half-cheetah and swimmer: the checks they share (schema, floor rule, validation, observation, env, reward).

Both are planar capsule chains whose stock envs never terminate, so each check is written once and the
per-task facts are a ChainCase; what only one of them has stays in test_half_cheetah.py / test_swimmer.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax.numpy as jp
import numpy as np
import pytest
from model_helpers import compiled_design, lowest_robot_point, posed
from model_helpers import with_values as with_default
from task_cases import assert_documented_metrics, each_case, each_task, one, rollout_with_env_keys

from shared.design_space import FLOOR_CLEARANCE, InvalidDesign
from shared.rewards.compile import compile_reward
from shared.tasks import get_task
from shared.tasks.base import Task
from shared.tasks.half_cheetah import HALF_CHEETAH
from shared.tasks.swimmer import SWIMMER


@dataclass(frozen=True)
class ChainCase:
    """What the shared checks need to know about a never-terminating task."""

    task: Task
    size: int
    action_size: int
    dt: float
    score_3d_includes_height: bool
    nq: int
    invalid: dict[str, tuple[object, str, str]]  # case -> (params, the one broken param, its rule)
    broken: tuple[tuple[list[object], list[tuple[str, str]], tuple[str, ...]], ...]  # params, issues, 1st message
    positivity: tuple[tuple[float, ...], list[tuple[str, str]]]  # values past the bounds, expected issues
    obs_size: int
    obs_layout_fragment: str
    obs_q_start: int  # the stock observation is q[obs_q_start:] then qd
    forward_x: Callable[[Any], Any]  # the x position the stock forward velocity differentiates
    ctrl_weight: float
    reward_tolerance: tuple[float, float]  # (rel, abs) of the reward against the stock formula
    # Forward reward and control cost fed to the stock program, and the reward it must return.
    reward_probe: tuple[float, float, float]


_cheetah = partial(with_default, HALF_CHEETAH.design_space.default)
_swim = partial(with_default, SWIMMER.design_space.default)

HALF_CHEETAH_CASE = ChainCase(
    task=HALF_CHEETAH, size=24, action_size=6, dt=0.05, score_3d_includes_height=True, nq=9,
    invalid={
        "too few": (list(HALF_CHEETAH.design_space.default[:23]), "parameters", "count"),
        "too many": ([*HALF_CHEETAH.design_space.default, 0.05], "parameters", "count"),
        "not a list": ("0.5 0.5", "parameters", "type"),
        "string": (_cheetah(p3="0.7"), "p3", "number"),
        "None": (_cheetah(p12=None), "p12", "number"),
        "bool": (_cheetah(p17=True), "p17", "number"),
        "NaN": (_cheetah(p5=math.nan), "p5", "finite"),
        "inf": (_cheetah(p16=-math.inf), "p16", "finite"),
        "coordinate out of bounds": (_cheetah(p1=-2.5), "p1", "bounds"),
        "radius out of bounds": (_cheetah(p20=0.25), "p20", "bounds"),
        "zero radius": (_cheetah(p24=0.0), "p24", "bounds"),
        "negative radius": (_cheetah(p18=-0.04), "p18", "bounds"),
        "torso behind the root": (_cheetah(p1=0.1), "p1", "torso_spans_root"),
        "torso ahead of the root": (_cheetah(p2=-0.1), "p2", "torso_spans_root"),
        "torso shorter than its radius": (_cheetah(p1=-0.02, p2=0.02, p3=0.3), "p17", "radius_lt_length"),
        "head shorter than its radius": (_cheetah(p3=0.52, p4=0.02), "p18", "radius_lt_length"),
        "zero-length back thigh": (_cheetah(p5=0.0, p6=0.0), "p19", "radius_lt_length"),
        "back shin shorter than its radius": (_cheetah(p7=-0.03, p8=-0.02), "p20", "radius_lt_length"),
        "front foot shorter than its radius": (_cheetah(p15=0.01, p16=-0.03, p24=0.04), "p24", "radius_lt_length"),
    },
    broken=((_cheetah(p1=3.0, p5=math.nan, p20=0.0), [("p1", "bounds"), ("p5", "finite"), ("p20", "bounds")],
             ("3", "[-2, 2]")),),
    positivity=(tuple(float(x) for x in _cheetah(p19=0.0, p23=-0.01)), [("p19", "positive"), ("p23", "positive")]),
    obs_size=17,  # stock Brax: q[1:] (8) + qd (9)
    obs_layout_fragment="obs[2:8]: joint_angles", obs_q_start=1,
    forward_x=lambda ps: ps.x.pos[0, 0],  # the torso body's world x
    ctrl_weight=0.1, reward_tolerance=(1e-4, 1e-4), reward_probe=(2.0, 0.6, 1.4),
)

SWIMMER_CASE = ChainCase(
    task=SWIMMER, size=6, action_size=2, dt=0.04, score_3d_includes_height=False, nq=5,
    invalid={
        "too few": ([1.0, 1.0, 1.0, 0.1, 0.1], "parameters", "count"),
        "too many": ([*SWIMMER.design_space.default, 0.1], "parameters", "count"),
        "not a list": ({"p1": 1.0}, "parameters", "type"),
        "string": (_swim(p2="1.0"), "p2", "number"),
        "None": (_swim(p6=None), "p6", "number"),
        "NaN": (_swim(p1=math.nan), "p1", "finite"),
        "inf": (_swim(p4=math.inf), "p4", "finite"),
        "length out of bounds": (_swim(p3=3.5), "p3", "bounds"),
        "radius out of bounds": (_swim(p5=0.6), "p5", "bounds"),
        "zero length": (_swim(p2=0.0), "p2", "bounds"),
        "negative radius": (_swim(p4=-0.1), "p4", "bounds"),
        "front radius >= length": (_swim(p1=0.2, p4=0.2), "p4", "radius_lt_length"),
        "mid radius > length": (_swim(p2=0.3, p5=0.45), "p5", "radius_lt_length"),
        "back radius > length": (_swim(p3=0.1, p6=0.11), "p6", "radius_lt_length"),
    },
    broken=(([0.05, 1.0, math.nan, 0.1, 0.1, 0.7], [("p1", "bounds"), ("p3", "finite"), ("p6", "bounds")],
             ("0.05", "[0.1, 3]")),
            ([0.2, 0.2, 0.2, 0.3, 0.3, 0.3], [(p, "radius_lt_length") for p in ("p4", "p5", "p6")], ())),
    positivity=((1.0, 0.0, 1.0, 0.1, 0.1, -0.1), [("p2", "positive"), ("p6", "positive")]),
    obs_size=8,  # stock Brax: q[2:] (3) + qd (5)
    obs_layout_fragment="obs[6:8]: joint_velocities", obs_q_start=2,
    forward_x=lambda ps: ps.q[0],  # the x slider, as stock Brax differentiates it
    ctrl_weight=1e-4, reward_tolerance=(1e-4, 1e-5), reward_probe=(0.5, 0.002, 0.498),
)

CASES = (HALF_CHEETAH_CASE, SWIMMER_CASE)
TASKS = each_task(CASES)


# ---- schema, floor rule and the published best ------------------------------------------------------
@pytest.mark.parametrize("case", TASKS)
def test_registry_and_schema(case):
    task, space = case.task, case.task.design_space
    assert get_task(task.name) is task
    assert space.size == case.size and space.names == [f"p{i}" for i in range(1, case.size + 1)]
    assert len(space.default) == case.size and space.validate(space.default) == []
    assert task.action_size == case.action_size
    assert task.physics.dt == pytest.approx(case.dt)
    assert task.score_3d_includes_height is case.score_3d_includes_height
    assert task.summary()["default"] == list(space.default)


@pytest.mark.parametrize("case", TASKS)
def test_default_starts_just_above_the_floor(case):
    model = compiled_design(case.task, case.task.design_space.default)
    assert lowest_robot_point(model, posed(model)) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
    np.testing.assert_array_equal(model.key_qpos[0], np.zeros(case.nq))


@pytest.mark.parametrize("case", TASKS)
def test_published_best_validates_compiles_and_starts_above_the_floor(case):
    best = case.task.published_best
    assert case.task.design_space.validate(best) == []
    model = compiled_design(case.task, best)
    assert lowest_robot_point(model, posed(model)) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)


# ---- validation -----------------------------------------------------------------------------------
@pytest.mark.parametrize(("case", "invalid"), each_case(CASES, lambda c: c.invalid.items()))
def test_invalid_designs_are_rejected_before_mujoco(case, invalid, monkeypatch):
    params, param, rule = invalid
    space = case.task.design_space
    issues = space.validate(params)
    assert [(i.param, i.rule) for i in issues] == [(param, rule)], issues
    assert param in issues[0].message
    # Nothing reaches MuJoCo: the MJCF is never built.
    monkeypatch.setattr(type(space), "build", lambda self, v: pytest.fail("an invalid design reached build()"))
    with pytest.raises(InvalidDesign) as raised:
        space.to_xml(params)
    assert raised.value.issues == issues


@pytest.mark.parametrize("case", TASKS)
def test_every_broken_rule_is_reported(case):
    for params, expected, fragments in case.broken:
        issues = case.task.design_space.validate(params)
        assert [(i.param, i.rule) for i in issues] == expected
        for fragment in fragments:
            assert fragment in issues[0].message, (fragment, issues[0].message)


@pytest.mark.parametrize("case", TASKS)
def test_positivity_rule_backs_up_the_bounds(case):
    """The radii's positivity is a rule of its own, not only a consequence of today's bounds."""
    values, expected = case.positivity
    assert [(i.param, i.rule) for i in case.task.design_space.geometric_issues(values)] == expected


# ---- observation, environment, metrics, reward ------------------------------------------------------
@pytest.mark.parametrize("case", TASKS)
def test_observation_layout_tiles_the_observation(case):
    fields = case.task.obs_fields
    assert fields[0].start == 0
    for a, b in zip(fields, fields[1:], strict=False):
        assert a.stop == b.start and a.stop > a.start
    assert case.task.obs_size == case.obs_size
    assert case.obs_layout_fragment in case.task.observation_layout_text()


@pytest.mark.parametrize("case", TASKS)
def test_env_resets_and_steps(case, stock_env):
    rollout = rollout_with_env_keys(stock_env, case.task.name)
    states, steps = rollout.trajectory, len(rollout.actions)
    assert rollout.states[0].obs.shape == (2, case.obs_size)
    assert states.obs.shape == (2, steps, case.obs_size)
    assert np.isfinite(np.asarray(states.obs)).all() and np.isfinite(np.asarray(states.reward)).all()
    assert not np.asarray(states.done).any()  # neither task ever terminates
    # The observation is stock Brax's: positions without the root's planar sliders, then velocities.
    ps = states.pipeline_state
    np.testing.assert_array_equal(states.obs, jp.concatenate([ps.q[..., case.obs_q_start:], ps.qd], axis=-1))


@pytest.mark.parametrize("case", TASKS)
def test_every_documented_metric_is_present_with_its_shape(case, stock_env):
    rollout = rollout_with_env_keys(stock_env, case.task.name)
    for i in range(2):
        metrics = rollout.metrics(case.task, len(rollout.actions), i)
        assert_documented_metrics(case.task, metrics)
        _, last, _ = rollout.transition(len(rollout.actions), i)
        np.testing.assert_allclose(metrics["joint_velocities"], last.qd[3:])


@pytest.mark.parametrize("case", TASKS)
def test_stock_reward_program_equals_the_stock_formula(case, stock_env):
    rollout = rollout_with_env_keys(stock_env, case.task.name)
    rel, abs_ = case.reward_tolerance
    last = rollout.states[-1]
    for i in range(2):
        prev, cur, action = rollout.transition(len(rollout.actions), i)
        x_velocity = (float(case.forward_x(cur)) - float(case.forward_x(prev))) / float(rollout.env.dt)
        ctrl = case.ctrl_weight * float(np.sum(np.square(action)))
        assert float(last.reward[i]) == pytest.approx(1.0 * x_velocity - ctrl, rel=rel, abs=abs_)
        assert float(last.metrics["reward/ctrl"][i]) == pytest.approx(-ctrl, rel=1e-5)
        assert float(last.metrics["reward/forward"][i]) == pytest.approx(x_velocity, rel=rel, abs=abs_)
    # The program reads only documented metrics keys.
    forward, ctrl_cost, expected = case.reward_probe
    fn = compile_reward(case.task.stock_reward_source())
    metrics = {m.name: jp.zeros(m.shape) for m in case.task.metric_specs}
    metrics.update(forward_reward=jp.array(forward), ctrl_cost=jp.array(ctrl_cost))
    reward, components = fn(jp.zeros(case.obs_size), jp.ones(case.action_size), jp.zeros(case.action_size),
                            rollout.env.dt, metrics)
    assert float(reward) == pytest.approx(expected) and set(components) == {"forward", "ctrl"}


def test_rollout_steps_are_the_stepped_states(stock_env):
    """The stacked trajectory's step t is the state after actions[t] (a guard on the shared helper)."""
    rollout = rollout_with_env_keys(stock_env, "swimmer")
    assert rollout.trajectory.obs.shape[:2] == (2, len(rollout.actions)) == (2, len(rollout.states) - 1)
    np.testing.assert_array_equal(one(rollout.trajectory, 1, 3).obs, rollout.states[4].obs[1])
    np.testing.assert_array_equal(one(rollout.trajectory.pipeline_state, 0, 0).q, rollout.transition(1, 0)[1].q)
