"""Properties every task's design space must have (task-specific rules live in tests/tasks/)."""

from __future__ import annotations

import math
from importlib import resources

import mujoco
import numpy as np
import pytest

from shared.design_space import FLOOR_CLEARANCE
from shared.tasks import TASK_NAMES, get_task

TASKS = [get_task(n) for n in TASK_NAMES]
ids = [t.name for t in TASKS]


def lowest_point(model: mujoco.MjModel) -> float:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    low = math.inf
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        size, center = model.geom_size[g], data.geom_xpos[g]
        axis_z = data.geom_xmat[g].reshape(3, 3)[2, 2]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            low = min(low, center[2] - abs(axis_z) * size[1] - size[0])
        else:
            low = min(low, center[2] - size[0])
    return low


@pytest.mark.parametrize("task", TASKS, ids=ids)
def test_default_design_reproduces_the_stock_model(task):
    stock = mujoco.MjModel.from_xml_path(str(resources.files("brax") / "envs/assets" / task.stock_xml))
    model = mujoco.MjModel.from_xml_string(task.design_space.to_xml(task.design_space.default))
    assert model.nbody == stock.nbody and model.nu == stock.nu
    np.testing.assert_allclose(model.body_mass, stock.body_mass, atol=1e-6)
    if task.name != "ant":
        assert model.ngeom == stock.ngeom
        np.testing.assert_allclose(model.geom_size, stock.geom_size, atol=1e-6)
        return
    # The stock Brax ant's four massless foot spheres are not in the reference's model (docs/physics.md); every
    # other stock geom is there, in order, with its size.
    names = [model.geom(i).name for i in range(model.ngeom)]
    stock_names = [stock.geom(i).name for i in range(stock.ngeom)]
    assert [n for n in stock_names if n not in names] == ["left_foot_geom", "right_foot_geom", "third_foot_geom",
                                                           "fourth_foot_geom"]
    assert names == [n for n in stock_names if n in names]
    np.testing.assert_allclose(model.geom_size, [stock.geom_size[stock.geom(n).id] for n in names], atol=1e-6)


@pytest.mark.parametrize("task", TASKS, ids=ids)
@pytest.mark.parametrize("which", ["default", "published_best"])
def test_designs_validate_compile_and_rest_just_above_the_floor(task, which):
    params = task.design_space.default if which == "default" else task.published_best
    assert task.design_space.validate(params) == []
    model = mujoco.MjModel.from_xml_string(task.design_space.to_xml(params))
    assert lowest_point(model) == pytest.approx(FLOOR_CLEARANCE + _floor_z(model), abs=1e-6)


def _floor_z(model: mujoco.MjModel) -> float:
    return float(model.geom_pos[model.geom("floor").id][2])


@pytest.mark.parametrize("task", TASKS, ids=ids)
def test_designs_differ_only_in_mjx_array_fields(task):
    """DESIGN.md §6: designs of one task stack for batched MJX — among the static (numpy) fields of
    mjx.Model only the height-field culling bound `_impl.geom_rbound_hfield` differs, and for the
    free-floating ant the `init` keyframe (its resting height is part of qpos); a batched trainer
    takes both per candidate."""
    import dataclasses

    from mujoco import mjx

    def static(model, prefix=""):
        out = {}
        for f in dataclasses.fields(model):
            value = getattr(model, f.name)
            if dataclasses.is_dataclass(value):
                out.update(static(value, prefix + f.name + "."))
            elif isinstance(value, np.ndarray):
                out[prefix + f.name] = value
        return out

    a, b = (static(mjx.put_model(mujoco.MjModel.from_xml_string(task.design_space.to_xml(p))))
            for p in (task.design_space.default, task.published_best))
    assert a.keys() == b.keys()
    expected = ["key_qpos", "_impl.geom_rbound_hfield"] if task.root_z_qpos == 2 else ["_impl.geom_rbound_hfield"]
    assert [k for k in a if a[k].shape != b[k].shape or not np.array_equal(a[k], b[k])] == expected


@pytest.mark.parametrize("task", TASKS, ids=ids)
def test_schema_is_complete_and_default_within_bounds(task):
    space = task.design_space
    assert [p.name for p in space.parameters] == [f"p{i + 1}" for i in range(space.size)]
    assert len(space.default) == space.size
    for p, d in zip(space.parameters, space.default, strict=True):
        assert p.low < p.high and p.low <= d <= p.high, p.name
        assert p.meaning and p.unit


@pytest.mark.parametrize("task", TASKS, ids=ids)
def test_observation_layout_tiles_the_observation(task):
    starts = [f.start for f in task.obs_fields]
    stops = [f.stop for f in task.obs_fields]
    assert starts[0] == 0 and starts[1:] == stops[:-1]
    assert all(f.stop > f.start and f.meaning for f in task.obs_fields)


@pytest.mark.parametrize("task", TASKS, ids=ids)
def test_generic_rules_name_the_parameter_and_rule(task):
    space = task.design_space
    d = list(space.default)
    assert [i.rule for i in space.validate(d[:-1])] == ["count"]
    assert [i.rule for i in space.validate("not a list")] == ["type"]
    bad = d.copy()
    bad[0] = float("nan")
    assert [(i.param, i.rule) for i in space.validate(bad)] == [("p1", "finite")]
    bad = d.copy()
    bad[-1] = "x"
    assert [(i.param, i.rule) for i in space.validate(bad)] == [(f"p{space.size}", "number")]
    bad = d.copy()
    bad[1] = space.parameters[1].high + 1.0
    issues = space.validate(bad)
    assert [(i.param, i.rule) for i in issues] == [("p2", "bounds")]
    assert str(space.parameters[1].high) in issues[0].message or f"{space.parameters[1].high:g}" in issues[0].message


@pytest.mark.parametrize("task", TASKS, ids=ids)
def test_invalid_designs_never_reach_mujoco(task, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("MuJoCo was called for an invalid design")

    monkeypatch.setattr(mujoco.MjModel, "from_xml_string", boom)
    from shared.design_space import InvalidDesign

    with pytest.raises(InvalidDesign) as err:
        task.design_space.to_xml(list(task.design_space.default)[:-1])
    assert err.value.issues[0].rule == "count"


@pytest.mark.parametrize("task", TASKS, ids=ids)
def test_stock_env_steps_with_every_metric_documented(task, stock_env):
    import jax
    import jax.numpy as jp

    env, reset, step = stock_env(task.name)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 2))
    assert state.obs.shape == (2, task.obs_size)
    state = step(state, jp.zeros((2, env.action_size)))
    metrics = task.metrics(jax.tree_util.tree_map(lambda x: x[0], state.pipeline_state),
                           jax.tree_util.tree_map(lambda x: x[0], state.pipeline_state),
                           jp.zeros(env.action_size), env.dt)
    assert set(metrics) == set(task.metrics_keys)
    for spec in task.metric_specs:
        value = np.asarray(metrics[spec.name])
        assert value.shape == spec.shape, spec.name
        assert np.all(np.isfinite(value)), spec.name
    assert np.all(np.isfinite(np.asarray(state.reward)))
    assert np.all(np.asarray(state.metrics["distance_2d"]) >= 0)
