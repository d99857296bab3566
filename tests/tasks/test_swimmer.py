"""Swimmer task: stock equivalence, the published design, validation, observation, env and reward."""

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
from shared.tasks.swimmer import SWIMMER

TASK = get_task("swimmer")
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
    return mujoco.MjModel.from_xml_path(str(resources.files("brax") / "envs/assets/swimmer.xml"))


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
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
        for end in (data.geom_xpos[g] + model.geom_size[g, 1] * axis, data.geom_xpos[g] - model.geom_size[g, 1] * axis):
            low = min(low, end[2] - model.geom_size[g, 0])
    return low


def diverges(model: mujoco.MjModel, env_steps: int = 150) -> bool:
    """Whether full-amplitude square-wave strokes drive the state non-finite (MuJoCo on the CPU)."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("init").id)
    for t in range(env_steps):
        data.ctrl[:] = np.sign(np.sin(0.5 * t + 1.5 * np.arange(model.nu)))
        mujoco.mj_step(model, data, nstep=TASK.physics.n_frames)
        if data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number or not np.isfinite(data.qpos).all():
            return True
    return False


# ---- stock equivalence ------------------------------------------------------------------------
def test_registry_and_schema():
    assert TASK is SWIMMER
    assert SPACE.size == 6 and SPACE.names == [f"p{i}" for i in range(1, 7)]
    assert SPACE.validate(DEFAULT) == []
    assert TASK.action_size == 2
    assert TASK.physics.dt == pytest.approx(0.04)
    assert TASK.score_3d_includes_height is False
    assert TASK.summary()["default"] == [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]


def test_default_vector_is_the_stock_segments(stock):
    lengths, radii = [], []
    for g in range(1, stock.ngeom):  # torso, mid, back capsules in body order
        a, b = capsule_ends(stock, g)
        lengths.append(float(np.linalg.norm(b - a)))
        radii.append(float(stock.geom_size[g, 0]))
    assert lengths + radii == pytest.approx(list(DEFAULT), abs=1e-12)


def test_default_equals_stock(stock):
    model = compile_design(DEFAULT)
    counts = {"body": "nbody", "geom": "ngeom", "joint": "njnt", "actuator": "nu"}
    for kind, count in counts.items():
        ours = [getattr(model, kind)(i).name for i in range(getattr(model, count))]
        theirs = [getattr(stock, kind)(i).name for i in range(getattr(stock, count))]
        assert ours == theirs, kind
    np.testing.assert_allclose(model.body_mass, stock.body_mass, atol=1e-6)
    np.testing.assert_allclose(model.geom_size, stock.geom_size, atol=1e-6)
    # Everything else of the robot is the stock's too, but for the floor rule's lift (see "Deviation").
    np.testing.assert_allclose(model.body_pos[2:], stock.body_pos[2:], atol=1e-12)
    np.testing.assert_allclose(model.geom_pos[1:], stock.geom_pos[1:], atol=1e-12)
    for field in ("body_ipos", "body_inertia", "jnt_type", "jnt_axis", "jnt_pos", "jnt_range", "jnt_limited",
                  "dof_armature", "dof_damping", "actuator_gear", "actuator_ctrlrange", "geom_type", "geom_contype",
                  "geom_conaffinity", "geom_condim"):
        np.testing.assert_allclose(getattr(model, field), getattr(stock, field), atol=1e-9, err_msg=field)
    for option in ("timestep", "iterations", "ls_iterations", "solver", "density", "viscosity"):
        assert getattr(model.opt, option) == getattr(stock.opt, option), option
    # The one physics deviation: RK4 where Brax's copy falls back to Euler.
    assert stock.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4


def test_floor_rule_places_the_swimmer_just_above_the_floor():
    model = compile_design(DEFAULT)
    assert model.geom_pos[0, 2] == 0.0  # floor at z = 0, where the floor rule measures from
    assert model.body_pos[1, 2] == pytest.approx(0.1 + FLOOR_CLEARANCE, abs=1e-12)
    assert lowest_point(model) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
    np.testing.assert_array_equal(model.key_qpos[0], np.zeros(5))


# ---- the published best design ----------------------------------------------------------------
def test_published_best_validates_compiles_and_starts_above_the_floor():
    best = TASK.published_best
    assert SPACE.validate(best) == []
    model = compile_design(best)
    assert lowest_point(model) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
    lengths = [float(np.linalg.norm(np.subtract(*capsule_ends(model, g)))) for g in range(1, 4)]
    assert lengths == pytest.approx(best[:3], abs=1e-12)
    assert model.geom_size[1:, 0] == pytest.approx(best[3:], abs=1e-12)
    # rot2 half a mid segment ahead of the root, rot3 one mid segment behind rot2 (stock layout).
    np.testing.assert_allclose(model.body_pos[2], [0.17, 0, 0], atol=1e-12)
    np.testing.assert_allclose(model.body_pos[3], [-0.34, 0, 0], atol=1e-12)


def test_published_best_needs_rk4():
    """The reason for the integrator deviation: Euler diverges on the published design, RK4 does not."""
    with mujoco_warnings() as caught:
        model = compile_design(TASK.published_best)
        assert not diverges(model)
        assert caught == []
        model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        assert diverges(model)
    assert any("unstable" in w for w in caught)


# ---- validation -------------------------------------------------------------------------------
def with_values(**changes: object) -> list[object]:
    values: list[object] = list(DEFAULT)
    for name, value in changes.items():
        values[int(name[1:]) - 1] = value
    return values


INVALID = [
    ("too few", [1.0, 1.0, 1.0, 0.1, 0.1], "parameters", "count"),
    ("too many", [*DEFAULT, 0.1], "parameters", "count"),
    ("not a list", {"p1": 1.0}, "parameters", "type"),
    ("string", with_values(p2="1.0"), "p2", "number"),
    ("None", with_values(p6=None), "p6", "number"),
    ("NaN", with_values(p1=math.nan), "p1", "finite"),
    ("inf", with_values(p4=math.inf), "p4", "finite"),
    ("length out of bounds", with_values(p3=3.5), "p3", "bounds"),
    ("radius out of bounds", with_values(p5=0.6), "p5", "bounds"),
    ("zero length", with_values(p2=0.0), "p2", "bounds"),
    ("negative radius", with_values(p4=-0.1), "p4", "bounds"),
    ("front radius >= length", with_values(p1=0.2, p4=0.2), "p4", "radius_lt_length"),
    ("mid radius > length", with_values(p2=0.3, p5=0.45), "p5", "radius_lt_length"),
    ("back radius > length", with_values(p3=0.1, p6=0.11), "p6", "radius_lt_length"),
]


@pytest.mark.parametrize(("case", "params", "param", "rule"), INVALID, ids=[c[0] for c in INVALID])
def test_invalid_designs_are_rejected_before_mujoco(case, params, param, rule, monkeypatch):
    issues = SPACE.validate(params)
    assert [(i.param, i.rule) for i in issues] == [(param, rule)], issues
    assert param in issues[0].message
    monkeypatch.setattr(type(SPACE), "build", lambda self, v: pytest.fail("an invalid design reached build()"))
    with pytest.raises(InvalidDesign) as raised:
        SPACE.to_xml(params)
    assert raised.value.issues == issues


def test_every_broken_rule_is_reported():
    issues = SPACE.validate([0.05, 1.0, math.nan, 0.1, 0.1, 0.7])
    assert [(i.param, i.rule) for i in issues] == [("p1", "bounds"), ("p3", "finite"), ("p6", "bounds")]
    assert "0.05" in issues[0].message and "[0.1, 3]" in issues[0].message
    issues = SPACE.validate([0.2, 0.2, 0.2, 0.3, 0.3, 0.3])
    assert [(i.param, i.rule) for i in issues] == [(p, "radius_lt_length") for p in ("p4", "p5", "p6")]


def test_positivity_rule_backs_up_the_bounds():
    assert [(i.param, i.rule) for i in SPACE.geometric_issues((1.0, 0.0, 1.0, 0.1, 0.1, -0.1))] == [
        ("p2", "positive"), ("p6", "positive")]


# ---- observation, environment, metrics, reward ---------------------------------------------------
def test_observation_layout_tiles_the_observation():
    fields = TASK.obs_fields
    assert fields[0].start == 0
    for a, b in zip(fields, fields[1:], strict=False):
        assert a.stop == b.start and a.stop > a.start
    assert TASK.obs_size == 8  # stock Brax: q[2:] (3) + qd (5)
    assert "obs[6:8]: joint_velocities" in TASK.observation_layout_text()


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
    env, first, states, _ = rollout
    assert first.obs.shape == (2, TASK.obs_size)
    assert states.obs.shape == (2, N_STEPS, TASK.obs_size)
    assert np.isfinite(np.asarray(states.obs)).all() and np.isfinite(np.asarray(states.reward)).all()
    assert not np.asarray(states.done).any()  # the swimmer never terminates
    ps = states.pipeline_state
    np.testing.assert_array_equal(states.obs, jp.concatenate([ps.q[..., 2:], ps.qd], axis=-1))
    # Stock reset noise: uniform +-0.1 on every position and velocity (no height slider to protect).
    assert (np.abs(np.asarray(first.pipeline_state.q)) <= 0.1).all()
    assert (np.abs(np.asarray(first.pipeline_state.qd)) <= 0.1).all()
    # The swimmer's score is planar: its 3-D variant ignores the raised height.
    np.testing.assert_allclose(states.metrics["distance_3d"], states.metrics["distance_2d"], rtol=1e-6)
    assert float(states.metrics["distance_2d"][0, -1]) == pytest.approx(
        float(np.linalg.norm(np.asarray(ps.x.pos[0, -1, 0, :2]))), rel=1e-5)


def test_every_documented_metric_is_present_with_its_shape(rollout):
    env, _, states, actions = rollout
    prev, last = pick(states.pipeline_state, 1, N_STEPS - 2), pick(states.pipeline_state, 1, N_STEPS - 1)
    metrics = TASK.metrics(prev, last, actions[1, -1], env.dt)
    assert tuple(metrics) == TASK.metrics_keys
    for spec in TASK.metric_specs:
        value = np.asarray(metrics[spec.name])
        assert value.shape == spec.shape, spec.name
        assert np.isfinite(value).all(), spec.name
    qd = np.asarray(last.qd)
    np.testing.assert_allclose(metrics["segment_angular_velocities"],
                               [qd[2], qd[2] + qd[3], qd[2] + qd[3] + qd[4]], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(metrics["joint_velocities"], qd[3:])
    assert float(metrics["heading_rate"]) == pytest.approx(float(qd[2]))
    assert float(metrics["y_velocity"]) == pytest.approx((float(last.q[1]) - float(prev.q[1])) / float(env.dt),
                                                         rel=1e-4, abs=1e-5)


def test_stock_reward_program_equals_the_stock_formula(rollout):
    env, _, states, actions = rollout
    q = states.pipeline_state.q
    for i in range(2):
        x_velocity = (float(q[i, -1, 0]) - float(q[i, -2, 0])) / float(env.dt)
        ctrl = 1e-4 * float(np.sum(np.square(actions[i, -1])))
        assert float(states.reward[i, -1]) == pytest.approx(x_velocity - ctrl, rel=1e-4, abs=1e-5)
        assert float(states.metrics["reward/ctrl"][i, -1]) == pytest.approx(-ctrl, rel=1e-5)
        assert float(states.metrics["reward/forward"][i, -1]) == pytest.approx(x_velocity, rel=1e-4, abs=1e-5)
    # The program reads only documented metrics keys.
    fn = compile_reward(TASK.stock_reward_source())
    metrics = {m.name: jp.zeros(m.shape) for m in TASK.metric_specs}
    metrics.update(forward_reward=jp.array(0.5), ctrl_cost=jp.array(0.002))
    reward, components = fn(jp.zeros(TASK.obs_size), jp.ones(2), jp.zeros(2), env.dt, metrics)
    assert float(reward) == pytest.approx(0.498) and set(components) == {"forward", "ctrl"}
