"""HalfCheetah task: stock equivalence, the published design, validation, observation, env and reward."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from importlib import resources

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

from shared.design_space import FLOOR_CLEARANCE, InvalidDesign
from shared.envs import CoDesignEnv
from shared.rewards.compile import compile_reward
from shared.tasks import get_task
from shared.tasks.half_cheetah import HALF_CHEETAH

TASK = get_task("half_cheetah")
SPACE = TASK.design_space
DEFAULT = SPACE.default
N_STEPS = 12


def compile_design(params) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(SPACE.to_xml(params))


@contextlib.contextmanager
def mujoco_warnings() -> Iterator[list[str]]:
    """Collect MuJoCo's warnings instead of letting it print them and append them to ./MUJOCO_LOG.TXT."""
    caught: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(caught.append)
    try:
        yield caught
    finally:
        mujoco.set_mju_user_warning(previous)


@pytest.fixture(scope="module")
def stock() -> mujoco.MjModel:
    with mujoco_warnings() as caught:
        model = mujoco.MjModel.from_xml_path(str(resources.files("brax") / "envs/assets/half_cheetah.xml"))
    # Why the template writes the 14 kg total as a density: MuJoCo deprecates the stock's settotalmass.
    assert any("settotalmass" in w for w in caught)
    return model


def capsule_ends(model: mujoco.MjModel, geom: int) -> tuple[np.ndarray, np.ndarray]:
    """A capsule's segment ends in its body frame: pos -/+ half_length * axis."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[geom])
    axis = rot.reshape(3, 3)[:, 2]
    half = model.geom_size[geom, 1]
    return model.geom_pos[geom] - half * axis, model.geom_pos[geom] + half * axis


def lowest_point(model: mujoco.MjModel) -> float:
    """Lowest world z of any robot capsule at the `init` keyframe, from MuJoCo's kinematics."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("init").id)
    mujoco.mj_kinematics(model, data)
    low = math.inf
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
        for end in (data.geom_xpos[g] + model.geom_size[g, 1] * axis, data.geom_xpos[g] - model.geom_size[g, 1] * axis):
            low = min(low, end[2] - model.geom_size[g, 0])
    return low


# ---- stock equivalence ------------------------------------------------------------------------
def test_registry_and_schema():
    assert TASK is HALF_CHEETAH
    assert SPACE.size == 24 and SPACE.names == [f"p{i}" for i in range(1, 25)]
    assert len(DEFAULT) == 24 and SPACE.validate(DEFAULT) == []
    assert TASK.action_size == 6
    assert TASK.physics.dt == pytest.approx(0.05)
    assert TASK.summary()["default"] == list(DEFAULT)


def test_default_vector_is_derived_from_the_stock_capsules(stock):
    """p1..p16 are the stock capsules' segments (pos -/+ half_length*axis), each started at its joint."""
    geom = {stock.geom(g).name: g for g in range(stock.ngeom)}
    torso_a, torso_b = capsule_ends(stock, geom["torso"])
    assert (min(torso_a[0], torso_b[0]), max(torso_a[0], torso_b[0])) == pytest.approx(DEFAULT[0:2], abs=1e-12)
    # The head starts at the torso's front end; its stock segment vector runs from the end nearer it.
    near, far = sorted(capsule_ends(stock, geom["head"]), key=lambda e: np.linalg.norm(e - [0.5, 0, 0]))
    assert (DEFAULT[1] + far[0] - near[0], far[2] - near[2]) == pytest.approx(DEFAULT[2:4], abs=1e-9)
    for k, name in enumerate(("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")):
        near, far = sorted(capsule_ends(stock, geom[name]), key=np.linalg.norm)  # nearer the body's joint first
        assert far[1] == near[1] == 0.0
        assert (far[0] - near[0], far[2] - near[2]) == pytest.approx(DEFAULT[4 + 2 * k:6 + 2 * k], abs=1e-9), name
    radii = [stock.geom_size[geom[n], 0] for n in ("torso", "head", "bthigh", "bshin", "bfoot", "fthigh", "fshin",
                                                   "ffoot")]
    assert radii == pytest.approx(DEFAULT[16:], abs=1e-12)


def test_default_masses_and_sizes_equal_stock(stock):
    with mujoco_warnings() as caught:
        model = compile_design(DEFAULT)
    assert caught == []
    names = ("body", "geom", "joint", "actuator")
    counts = {"body": "nbody", "geom": "ngeom", "joint": "njnt", "actuator": "nu"}
    for kind in names:
        ours = [getattr(model, kind)(i).name for i in range(getattr(model, counts[kind]))]
        theirs = [getattr(stock, kind)(i).name for i in range(getattr(stock, counts[kind]))]
        assert ours == theirs, kind
    np.testing.assert_allclose(model.body_mass, stock.body_mass, atol=1e-6)
    np.testing.assert_allclose(model.geom_size, stock.geom_size, atol=1e-6)
    assert model.body_mass.sum() == pytest.approx(14.0, abs=1e-9)
    for field in ("jnt_type", "jnt_axis", "jnt_range", "jnt_limited", "jnt_stiffness", "jnt_solref", "jnt_solimp",
                  "dof_damping", "dof_armature", "actuator_gear", "actuator_ctrlrange", "geom_type", "geom_contype",
                  "geom_conaffinity", "geom_condim", "geom_friction", "geom_solref", "geom_solimp", "numeric_data"):
        np.testing.assert_allclose(getattr(model, field), getattr(stock, field), atol=1e-9, err_msg=field)
    assert (model.opt.timestep, model.opt.iterations, model.opt.ls_iterations, model.opt.solver) == (
        stock.opt.timestep, stock.opt.iterations, stock.opt.ls_iterations, stock.opt.solver)
    np.testing.assert_array_equal(model.opt.gravity, stock.opt.gravity)


def test_deviation_from_stock_is_as_documented(stock):
    """The module docstring's "Deviation": joints move <= 28 mm, COMs <= 20 mm, torso inertia <= 3 %."""
    model = compile_design(DEFAULT)
    joint_shift = np.linalg.norm(model.body_pos[2:] - stock.body_pos[2:], axis=1)
    assert joint_shift.max() < 0.028
    assert joint_shift[[0, 3]] == pytest.approx([0.0, 0.0], abs=1e-12)  # the hips stay at the torso's ends
    assert np.linalg.norm(model.body_ipos - stock.body_ipos, axis=1).max() < 0.020
    np.testing.assert_allclose(model.body_inertia[2:], stock.body_inertia[2:], rtol=1e-9)  # leg bodies unchanged
    np.testing.assert_allclose(model.body_inertia[1], stock.body_inertia[1], rtol=0.03)


def test_default_starts_on_the_floor():
    model = compile_design(DEFAULT)
    assert lowest_point(model) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
    np.testing.assert_array_equal(model.key_qpos[0], np.zeros(9))


# ---- the published best design ----------------------------------------------------------------
def test_published_best_validates_compiles_and_starts_above_the_floor():
    best = TASK.published_best
    assert SPACE.validate(best) == []
    model = compile_design(best)
    assert lowest_point(model) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
    assert model.body_mass.sum() == pytest.approx(14.0, abs=1e-9)
    # Its chain is the published XML's: each joint at the end of its parent's capsule.
    body = {model.body(i).name: i for i in range(model.nbody)}
    np.testing.assert_allclose(model.body_pos[body["bthigh"]], [-0.55, 0, 0], atol=1e-12)
    np.testing.assert_allclose(model.body_pos[body["fshin"]], [0.22, 0, -0.14], atol=1e-12)
    np.testing.assert_allclose(model.body_pos[body["ffoot"]], [0.18, 0, -0.12], atol=1e-12)
    foot = model.geom("ffoot").id
    assert sorted(capsule_ends(model, foot), key=np.linalg.norm)[1] == pytest.approx([-0.2, 0, -0.08], abs=1e-9)
    assert model.geom_size[foot, 0] == pytest.approx(0.02)


# ---- validation -------------------------------------------------------------------------------
def with_values(**changes: object) -> list[object]:
    values: list[object] = list(DEFAULT)
    for name, value in changes.items():
        values[int(name[1:]) - 1] = value
    return values


INVALID = [
    ("too few", list(DEFAULT[:23]), "parameters", "count"),
    ("too many", [*DEFAULT, 0.05], "parameters", "count"),
    ("not a list", "0.5 0.5", "parameters", "type"),
    ("string", with_values(p3="0.7"), "p3", "number"),
    ("None", with_values(p12=None), "p12", "number"),
    ("bool", with_values(p17=True), "p17", "number"),
    ("NaN", with_values(p5=math.nan), "p5", "finite"),
    ("inf", with_values(p16=-math.inf), "p16", "finite"),
    ("coordinate out of bounds", with_values(p1=-2.5), "p1", "bounds"),
    ("radius out of bounds", with_values(p20=0.25), "p20", "bounds"),
    ("zero radius", with_values(p24=0.0), "p24", "bounds"),
    ("negative radius", with_values(p18=-0.04), "p18", "bounds"),
    ("torso behind the root", with_values(p1=0.1), "p1", "torso_spans_root"),
    ("torso ahead of the root", with_values(p2=-0.1), "p2", "torso_spans_root"),
    ("torso shorter than its radius", with_values(p1=-0.02, p2=0.02, p3=0.3), "p17", "radius_lt_length"),
    ("head shorter than its radius", with_values(p3=0.52, p4=0.02), "p18", "radius_lt_length"),
    ("zero-length back thigh", with_values(p5=0.0, p6=0.0), "p19", "radius_lt_length"),
    ("back shin shorter than its radius", with_values(p7=-0.03, p8=-0.02), "p20", "radius_lt_length"),
    ("front foot shorter than its radius", with_values(p15=0.01, p16=-0.03, p24=0.04), "p24", "radius_lt_length"),
]


@pytest.mark.parametrize(("case", "params", "param", "rule"), INVALID, ids=[c[0] for c in INVALID])
def test_invalid_designs_are_rejected_before_mujoco(case, params, param, rule, monkeypatch):
    issues = SPACE.validate(params)
    assert [(i.param, i.rule) for i in issues] == [(param, rule)], issues
    assert param in issues[0].message
    # Nothing reaches MuJoCo: the MJCF is never built.
    monkeypatch.setattr(type(SPACE), "build", lambda self, v: pytest.fail("an invalid design reached build()"))
    with pytest.raises(InvalidDesign) as raised:
        SPACE.to_xml(params)
    assert raised.value.issues == issues


def test_every_broken_rule_is_reported():
    issues = SPACE.validate(with_values(p1=3.0, p5=math.nan, p20=0.0))
    assert [(i.param, i.rule) for i in issues] == [("p1", "bounds"), ("p5", "finite"), ("p20", "bounds")]
    assert "3" in issues[0].message and "[-2, 2]" in issues[0].message


def test_positivity_rule_backs_up_the_bounds():
    """The radii's positivity is a rule of its own, not only a consequence of today's bounds."""
    v = tuple(float(x) for x in with_values(p19=0.0, p23=-0.01))
    assert [(i.param, i.rule) for i in SPACE.geometric_issues(v)] == [("p19", "positive"), ("p23", "positive")]


# ---- observation, environment, metrics, reward ---------------------------------------------------
def test_observation_layout_tiles_the_observation():
    fields = TASK.obs_fields
    assert fields[0].start == 0
    for a, b in zip(fields, fields[1:], strict=False):
        assert a.stop == b.start and a.stop > a.start
    assert TASK.obs_size == 17  # stock Brax: q[1:] (8) + qd (9)
    assert "obs[2:8]: joint_angles" in TASK.observation_layout_text()


@pytest.fixture(scope="module")
def rollout():
    """One jitted rollout of N_STEPS random actions, vmapped over 2 environments (default design, stock reward)."""
    env = CoDesignEnv.from_design(TASK, DEFAULT)

    def run(rng):
        state = env.reset(rng)
        actions = jax.random.uniform(jax.random.fold_in(rng, 1), (N_STEPS, env.action_size), minval=-1.0, maxval=1.0)

        def body(s, a):
            s = env.step(s, a)
            return s, s

        _, states = jax.lax.scan(body, state, actions)
        return state, states, actions

    first, states, actions = jax.jit(jax.vmap(run))(jax.random.split(jax.random.PRNGKey(0), 2))
    return env, first, states, actions


def pick(tree, *index):
    return jax.tree_util.tree_map(lambda x: x[index], tree)


def test_env_resets_and_steps(rollout):
    env, first, states, actions = rollout
    assert first.obs.shape == (2, TASK.obs_size)
    assert states.obs.shape == (2, N_STEPS, TASK.obs_size)
    assert np.isfinite(np.asarray(states.obs)).all() and np.isfinite(np.asarray(states.reward)).all()
    assert not np.asarray(states.done).any()  # the half-cheetah never terminates
    # The observation is stock Brax's: positions without rootx, then velocities.
    ps = states.pipeline_state
    np.testing.assert_array_equal(states.obs, jp.concatenate([ps.q[..., 1:], ps.qd], axis=-1))
    # Reset noise on the rootz slide only lifts: the torso never starts below its floor-rule height.
    assert (np.asarray(first.pipeline_state.q[:, 1]) >= 0.0).all()


def test_every_documented_metric_is_present_with_its_shape(rollout):
    env, _, states, actions = rollout
    prev, last = pick(states.pipeline_state, 0, N_STEPS - 2), pick(states.pipeline_state, 0, N_STEPS - 1)
    metrics = TASK.metrics(prev, last, actions[0, -1], env.dt)
    assert tuple(metrics) == TASK.metrics_keys
    for spec in TASK.metric_specs:
        value = np.asarray(metrics[spec.name])
        assert value.shape == spec.shape, spec.name
        assert np.isfinite(value).all(), spec.name
    assert float(metrics["pitch"]) == pytest.approx(float(last.q[2]))
    assert float(metrics["up_z"]) == pytest.approx(math.cos(float(last.q[2])), abs=1e-6)
    np.testing.assert_allclose(metrics["joint_velocities"], last.qd[3:])
    # rootz slides from the floor-rule starting height (the torso's pos). Brax's x lags q by one
    # physics substep (MJX computes kinematics before integrating), hence the loose tolerance.
    start_z = float(compile_design(DEFAULT).body_pos[1, 2])
    assert float(metrics["torso_height"]) == float(last.x.pos[0, 2])
    assert float(metrics["torso_height"]) == pytest.approx(start_z + float(last.q[1]), abs=0.02)
    # The feet land within the rollout (the design starts FLOOR_CLEARANCE above the floor).
    contact = np.asarray(jax.vmap(TASK.foot_contact)(pick(states.pipeline_state, 0)))
    assert contact.shape == (N_STEPS, 2) and set(np.unique(contact)) == {0.0, 1.0}
    assert contact[:, 0].any() and contact[:, 1].any()


def test_stock_reward_program_equals_the_stock_formula(rollout):
    env, _, states, actions = rollout
    ps = states.pipeline_state
    for i in range(2):
        x_velocity = (float(ps.x.pos[i, -1, 0, 0]) - float(ps.x.pos[i, -2, 0, 0])) / float(env.dt)
        expected = 1.0 * x_velocity - 0.1 * float(np.sum(np.square(actions[i, -1])))
        assert float(states.reward[i, -1]) == pytest.approx(expected, rel=1e-4, abs=1e-4)
        assert float(states.metrics["reward/ctrl"][i, -1]) == pytest.approx(
            -0.1 * float(np.sum(np.square(actions[i, -1]))), rel=1e-5)
    # The program reads only documented metrics keys.
    fn = compile_reward(TASK.stock_reward_source())
    metrics = {m.name: jp.zeros(m.shape) for m in TASK.metric_specs}
    metrics.update(forward_reward=jp.array(2.0), ctrl_cost=jp.array(0.6))
    reward, components = fn(jp.zeros(TASK.obs_size), jp.ones(6), jp.zeros(6), env.dt, metrics)
    assert float(reward) == pytest.approx(1.4) and set(components) == {"forward", "ctrl"}
