"""Walker2d: design space (stock equivalence, rules, floor placement), observation, metrics, reward."""

from __future__ import annotations

import math
from types import SimpleNamespace

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest
from model_helpers import capsule_ends, compiled_design, lowest_robot_point, names, posed, stock_model_of
from model_helpers import with_values as with_default

from shared.design_space import FLOOR_CLEARANCE, InvalidDesign
from shared.rewards.compile import compile_reward, split_reward
from shared.rewards.programs import shipped_source
from shared.tasks import get_task
from shared.tasks.walker2d import FOOT_DOFS, WALKER2D, WALKER_JOINTS

TASK = WALKER2D
SPACE = TASK.design_space
DEFAULT = list(SPACE.default)
N_JOINTS = 6


def stock_model() -> mujoco.MjModel:
    return stock_model_of(TASK)


def compiled(params) -> mujoco.MjModel:
    return compiled_design(TASK, params)


def with_values(**changes: object) -> list[object]:
    return with_default(DEFAULT, **changes)


# ---- the default design is the stock Brax walker2d ----------------------------------------------
def test_registry_returns_the_walker():
    assert get_task("walker2d") is WALKER2D
    assert TASK.stock_xml == "walker2d.xml" and SPACE.size == 10 and TASK.action_size == 6
    assert [p.name for p in SPACE.parameters] == [p.name for p in get_task("hopper").design_space.parameters]


def test_default_reproduces_stock_masses_sizes_and_structure():
    stock, model = stock_model(), compiled(DEFAULT)
    assert names(model, "body", model.nbody) == names(stock, "body", stock.nbody)
    assert names(model, "geom", model.ngeom) == names(stock, "geom", stock.ngeom)
    assert names(model, "joint", model.njnt) == names(stock, "joint", stock.njnt)
    assert [model.actuator(i).trnid[0] for i in range(model.nu)] == [stock.actuator(i).trnid[0]
                                                                     for i in range(stock.nu)]
    np.testing.assert_allclose(model.body_mass, stock.body_mass, atol=1e-6)
    np.testing.assert_allclose(model.geom_size, stock.geom_size, atol=1e-6)
    for field in ("body_inertia", "body_iquat", "geom_quat", "geom_friction", "geom_margin", "geom_solimp",
                  "geom_contype", "geom_conaffinity", "geom_condim", "geom_type", "jnt_type", "jnt_axis",
                  "jnt_range", "jnt_limited", "dof_damping", "dof_armature", "actuator_gear",
                  "actuator_ctrlrange", "body_parentid", "numeric_data"):
        np.testing.assert_allclose(getattr(model, field), getattr(stock, field), atol=1e-6, err_msg=field)
    assert (model.opt.timestep, model.opt.iterations, model.opt.solver) == (0.002, 4, stock.opt.solver)
    assert model.opt.ls_iterations == stock.opt.ls_iterations


def test_default_geometry_equals_stock_in_the_world_frame():
    """Body frames differ only at the foot (see the module's Deviation); everything physical matches."""
    stock, model = stock_model(), compiled(DEFAULT)
    s, m = posed(stock, keyframe=False), posed(model)
    s_torso, m_torso = s.xpos[1], m.xpos[1]
    np.testing.assert_allclose(m.geom_xpos[1:] - m_torso, s.geom_xpos[1:] - s_torso, atol=1e-9)
    np.testing.assert_allclose(m.geom_xmat[1:], s.geom_xmat[1:], atol=1e-9)
    np.testing.assert_allclose(m.xanchor - m_torso, s.xanchor - s_torso, atol=1e-9)
    np.testing.assert_allclose(m.xipos[1:] - m_torso, s.xipos[1:] - s_torso, atol=1e-9)
    differing = [stock.body(b).name for b in range(1, stock.nbody)
                 if not np.allclose(model.body_pos[b], stock.body_pos[b], atol=1e-9)]
    assert differing == ["torso", "foot", "foot_left"]
    # The floor rule: the stock torso starts at 1.25 with the foot 0.04 above the floor, ours 0.002 above.
    assert m_torso[2] == pytest.approx(1.25 - 0.04 + FLOOR_CLEARANCE, abs=1e-12)


@pytest.mark.parametrize("leg", ["", "_left"], ids=["right", "left"])
def test_default_vector_is_read_off_the_stock_model(leg):
    """The stock walker's foot runs from the ankle (x = 0) to x = 0.2, radius 0.06: p5 = 0.2, p6 = 0."""
    stock = stock_model()
    data = posed(stock, keyframe=False)
    torso_top, torso_bottom = capsule_ends(stock, data, "torso_geom")
    heel, toe = capsule_ends(stock, data, f"foot{leg}_geom")  # the stock foot's z axis points backwards
    anchors = {stock.joint(j).name: data.xanchor[j] for j in range(stock.njnt)}
    ankle = anchors[f"foot{leg}_joint"]
    derived = [torso_top[2], anchors[f"thigh{leg}_joint"][2], anchors[f"leg{leg}_joint"][2], ankle[2],
               toe[0] - ankle[0], heel[0] - ankle[0],
               *(stock.geom_size[stock.geom(g).id][0] for g in ("torso_geom", f"thigh{leg}_geom", f"leg{leg}_geom",
                                                               f"foot{leg}_geom"))]
    np.testing.assert_allclose(derived, DEFAULT, atol=1e-9)
    assert torso_bottom[2] == pytest.approx(anchors[f"thigh{leg}_joint"][2])
    assert toe[2] == pytest.approx(ankle[2]) and heel[2] == pytest.approx(ankle[2])


# ---- published best and floor placement ---------------------------------------------------------
@pytest.mark.parametrize("params", [DEFAULT, list(WALKER2D.published_best)], ids=["default", "published_best"])
def test_design_validates_compiles_and_starts_just_above_the_floor(params):
    assert SPACE.validate(params) == []
    model = compiled(params)
    data = posed(model)
    assert np.all(model.key_qpos[0] == 0.0)  # the stock pose: every joint at zero
    assert lowest_robot_point(model, data) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
    torso_z = data.xpos[model.body("torso").id][2]
    assert torso_z == pytest.approx(SPACE.start_height(tuple(params)), abs=1e-9)
    assert WALKER2D.healthy_z[0] < torso_z < WALKER2D.healthy_z[1]


@pytest.mark.parametrize("leg", ["", "_left"], ids=["right", "left"])
def test_published_best_is_lifted_out_of_the_floor(leg):
    # Its leg and foot radii (0.03, 0.025) exceed its ankle height (0.02): unlifted, both would start in
    # the floor. The lift puts each leg's rounded end, the lowest point, FLOOR_CLEARANCE above it.
    best = WALKER2D.published_best
    assert best[3] - best[8] < 0 and best[3] - best[9] < 0
    model = compiled(best)
    data = posed(model)
    heel, toe = capsule_ends(model, data, f"foot{leg}_geom")
    _, leg_bottom = capsule_ends(model, data, f"leg{leg}_geom")
    assert leg_bottom[2] - best[8] == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
    assert heel[2] == pytest.approx(leg_bottom[2]) and heel[2] - best[9] > FLOOR_CLEARANCE
    assert toe[0] - heel[0] == pytest.approx(best[4] - best[5])


# ---- validation: every broken rule is named, and nothing invalid reaches MuJoCo ------------------
INVALID = {
    "count": (DEFAULT[:9], [("parameters", "count")]),
    "type": ("1.45 1.05", [("parameters", "type")]),
    "non-number": (with_values(p3="0.6"), [("p3", "number")]),
    "none": (with_values(p8=None), [("p8", "number")]),
    "bool": (with_values(p7=True), [("p7", "number")]),
    "nan": (with_values(p1=float("nan")), [("p1", "finite")]),
    "inf": (with_values(p5=float("inf")), [("p5", "finite")]),
    "above bounds": (with_values(p1=3.5), [("p1", "bounds")]),
    "below bounds": (with_values(p6=-0.9), [("p6", "bounds")]),
    "radius too large": (with_values(p10=0.25), [("p10", "bounds")]),
    # Radii are bounded below by 0.01, so a non-positive radius breaks its bounds.
    "zero radius": (with_values(p8=0.0), [("p8", "bounds")]),
    "negative radius": (with_values(p9=-0.04), [("p9", "bounds")]),
    "hip above torso top": (with_values(p2=1.5), [("p2", "monotone_z")]),
    "knee level with hip": (with_values(p3=1.05), [("p3", "monotone_z")]),
    "ankle above knee": (with_values(p4=0.7), [("p4", "monotone_z")]),
    "two orderings broken": (with_values(p2=1.5, p4=0.7), [("p2", "monotone_z"), ("p4", "monotone_z")]),
    "foot span reversed": (with_values(p5=0.0, p6=0.2), [("p5", "foot_span")]),
    "zero-length foot": (with_values(p5=0.1, p6=0.1), [("p5", "foot_span")]),
    "torso radius >= torso": (with_values(p1=1.09), [("p7", "radius_lt_length")]),
    "thigh radius >= thigh": (with_values(p3=1.01), [("p8", "radius_lt_length")]),
    "leg radius >= leg": (with_values(p3=0.13), [("p9", "radius_lt_length")]),
    "foot radius >= foot": (with_values(p5=0.05), [("p10", "radius_lt_length")]),
    # Torso centre 2.75 m above an ankle at 0.01: it would start at z = 2.802 > 2.
    "starts too high": (with_values(p1=3.0, p2=2.5, p3=1.0, p4=0.01), [("p2", "starts_healthy")]),
    # z0 = 1.997 is healthy, but the reset noise on the height may lift it to 2.002.
    "reset noise lifts it out": (with_values(p1=2.2, p2=1.87), [("p2", "starts_healthy")]),
    # Torso centre 0.775 m above an ankle at 0.1: it would start at z = 0.737 < 0.8 (healthy for the hopper).
    "starts too low": (with_values(p1=0.9, p2=0.65, p3=0.4), [("p2", "starts_healthy")]),
}


@pytest.mark.parametrize("case", INVALID, ids=list(INVALID))
def test_invalid_designs_are_rejected_naming_parameter_and_rule(case, monkeypatch):
    params, expected = INVALID[case]
    issues = SPACE.validate(params)
    assert [(i.param, i.rule) for i in issues] == expected
    for issue in issues:
        assert issue.param in issue.message or issue.param == "parameters"

    def boom(*args, **kwargs):
        raise AssertionError("MuJoCo was called for an invalid design")

    monkeypatch.setattr(mujoco.MjModel, "from_xml_string", boom)
    with pytest.raises(InvalidDesign) as err:
        SPACE.to_xml(params)
    assert [(i.param, i.rule) for i in err.value.issues] == expected


def test_just_inside_the_healthy_start_is_accepted():
    # z0 = 1.992; with the reset noise at most 1.997 < 2.
    params = with_values(p1=2.2, p2=1.86)
    assert SPACE.validate(params) == []
    assert SPACE.start_height(tuple(params)) == pytest.approx(1.992)


def test_messages_name_the_value_and_the_rule():
    (issue,) = SPACE.validate(with_values(p2=1.5))
    assert "1.5" in issue.message and "1.45" in issue.message and "p1 > p2 > p3 > p4" in issue.message
    (issue,) = SPACE.validate(with_values(p1=3.0, p2=2.5, p3=1.0, p4=0.01))
    assert "2.802" in issue.message and "(0.8, 2)" in issue.message and "walker2d" in issue.message
    (issue,) = SPACE.validate(with_values(p3=0.13))
    assert issue.value == 0.04 and "0.03" in issue.message  # radius 0.04 vs leg length 0.03


def test_positivity_guard_behind_the_bounds():
    # Unreachable through validate() while radii are bounded below by 0.01; the rule itself must hold.
    v = tuple(with_values(p9=0.0))
    assert [(i.param, i.rule) for i in SPACE.geometric_issues(v)] == [("p9", "positive")]


def test_analytic_start_height_matches_mujoco_across_designs():
    rng = np.random.default_rng(0)
    checked = 0
    while checked < 12:
        z = np.sort(rng.uniform(0.2, 2.0, 4))[::-1]
        toe, heel = rng.uniform(0.0, 0.5), rng.uniform(-0.6, 0.0)
        params = [*z, toe, heel, *rng.uniform(0.01, 0.2, 4)]
        if SPACE.validate(params):
            continue
        model = compiled(params)
        data = posed(model)
        assert data.xpos[1][2] == pytest.approx(SPACE.start_height(tuple(params)), abs=1e-9)
        assert lowest_robot_point(model, data) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
        checked += 1


# ---- observation, terminations, metrics and the stock reward ------------------------------------
def test_observation_layout_tiles_the_stock_observation():
    fields = TASK.obs_fields
    assert fields[0].start == 0 and all(a.stop == b.start for a, b in zip(fields, fields[1:], strict=False))
    assert TASK.obs_size == 17  # Brax's walker2d: 8 positions (no rootx) + 9 velocities
    assert [(f.name, f.start, f.stop) for f in fields] == [
        ("torso_z", 0, 1), ("pitch", 1, 2), ("joint_angles", 2, 8), ("x_velocity", 8, 9), ("z_velocity", 9, 10),
        ("pitch_rate", 10, 11), ("joint_velocities", 11, 17)]
    assert WALKER_JOINTS in TASK.observation_layout_text()


def fake_state(z: float = 1.2, pitch: float = 0.0, qd: float = 0.0, joint: float = 0.0):
    q = jp.array([0.0, z - 1.2, pitch, joint, 0.0, 0.0, 0.0, 0.0, 0.0])
    pos = jp.zeros((7, 3)).at[0, 2].set(z)
    return SimpleNamespace(q=q, qd=jp.full(9, qd), x=SimpleNamespace(pos=pos))


@pytest.mark.parametrize(("state", "healthy"), [
    (fake_state(), True),
    (fake_state(z=0.81), True), (fake_state(z=0.8), False), (fake_state(z=0.75), False),
    (fake_state(z=1.99), True), (fake_state(z=2.0), False),
    (fake_state(pitch=0.99), True), (fake_state(pitch=-1.0), False), (fake_state(pitch=1.3), False),
    # Brax's walker, unlike its hopper, has no state-range guard.
    (fake_state(qd=-150.0), True), (fake_state(joint=150.0), True),
], ids=["upright", "z 0.81", "z 0.8", "z 0.75", "z 1.99", "z 2", "pitch 0.99", "pitch -1", "pitch 1.3",
        "qd -150", "joint 150"])
def test_stock_terminations_as_published(state, healthy):
    assert bool(TASK.is_healthy(state)) is healthy


def test_reset_noise_and_physics_are_stock():
    assert (TASK.reset_noise_pos, TASK.reset_noise_vel, TASK.reset_vel_gaussian) == (5e-3, 5e-3, False)
    assert TASK.root_z_qpos == 1 and TASK.default_model.joint(TASK.root_z_qpos).name == "rootz"
    assert (TASK.physics.n_frames, TASK.physics.timestep) == (4, 0.002)
    assert TASK.physics.dt == pytest.approx(0.008)
    assert TASK.episode_length == 1000


@pytest.fixture(scope="module")
def rollout(stock_env):
    """Two envs reset and stepped 12 times with random actions (one compile, shared with the suite)."""
    env, reset, step = stock_env("walker2d")
    state = reset(jax.random.split(jax.random.PRNGKey(1), 2))
    states, actions = [state], []
    for key in jax.random.split(jax.random.PRNGKey(2), 12):
        action = jax.random.uniform(key, (2, env.action_size), minval=-1.0, maxval=1.0)
        state = step(state, action)
        states.append(state)
        actions.append(action)
    return env, states, actions


def one(tree, i: int):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def test_env_steps_with_every_metric_documented(rollout):
    env, states, actions = rollout
    assert states[0].obs.shape == (2, TASK.obs_size) and env.action_size == 6
    contact = np.zeros((2, 2))
    for t in range(1, len(states)):
        for i in range(2):
            prev, cur = one(states[t - 1].pipeline_state, i), one(states[t].pipeline_state, i)
            metrics = TASK.metrics(prev, cur, actions[t - 1][i], env.dt)
            assert list(metrics) == list(TASK.metrics_keys)
            for spec in TASK.metric_specs:
                value = np.asarray(metrics[spec.name])
                assert value.shape == spec.shape, spec.name
                assert np.all(np.isfinite(value)), spec.name
            z, pitch = float(cur.x.pos[0, 2]), float(cur.q[2])
            healthy = 0.8 < z < 2.0 and abs(pitch) < 1.0
            assert float(states[t].done[i]) == (0.0 if healthy else 1.0)
            contact[i] = np.maximum(contact[i], np.asarray(metrics["foot_contact"]))
    # It starts 2 mm up and lands: every env on some foot, and each foot touches down in some env.
    assert np.all(contact.max(axis=1) == 1.0) and np.all(contact.max(axis=0) == 1.0)
    # Full random torques tip the light walker past |pitch| = 1 within 0.1 s in env 0 (seen: step 10).
    assert float(states[-1].done[0]) == 1.0


def test_metrics_and_observation_read_the_right_state(rollout):
    env, states, actions = rollout
    prev, cur = one(states[-2].pipeline_state, 0), one(states[-1].pipeline_state, 0)
    m = TASK.metrics(prev, cur, actions[-1][0], env.dt)
    obs = np.asarray(states[-1].obs[0])
    q, qd = np.asarray(cur.q), np.asarray(cur.qd)
    torso_z = float(cur.x.pos[0, 2])
    assert float(m["torso_height"]) == pytest.approx(torso_z) and obs[0] == pytest.approx(torso_z)
    # Brax's x (MuJoCo's xpos) is computed before the last substep's integration of q, as in the stock
    # env, so it trails the rootz coordinate by at most one substep of motion.
    lag = float(abs(qd[1])) * TASK.physics.timestep * 1.5 + 1e-6
    assert torso_z == pytest.approx(float(TASK.default_model.body_pos[1][2]) + q[1], abs=lag)
    assert float(m["pitch"]) == pytest.approx(q[2]) and obs[1] == pytest.approx(q[2])
    assert float(m["pitch_rate"]) == pytest.approx(qd[2]) and float(m["up_z"]) == pytest.approx(math.cos(q[2]))
    np.testing.assert_allclose(m["joint_angles"], q[3:], atol=1e-7)
    np.testing.assert_allclose(obs[2:8], q[3:], atol=1e-7)
    np.testing.assert_allclose(m["foot_joint_velocities"], qd[list(FOOT_DOFS)], atol=1e-7)
    assert [TASK.default_model.joint(j).name for j in range(TASK.default_model.njnt)
            if TASK.default_model.jnt_dofadr[j] in FOOT_DOFS] == ["foot_joint", "foot_left_joint"]
    np.testing.assert_allclose(obs[8:], np.clip(qd, -10.0, 10.0), atol=1e-7)
    np.testing.assert_allclose(m["joint_velocities"], qd[3:], atol=1e-7)
    np.testing.assert_allclose(m["angular_velocity"], [0.0, qd[2], 0.0], atol=1e-7)
    # Brax's xd (one substep behind, like x) agrees that the torso turns about y only.
    np.testing.assert_allclose(np.asarray(cur.xd.ang[0])[[0, 2]], 0.0, atol=1e-5)
    dz = (float(cur.x.pos[0, 2]) - float(prev.x.pos[0, 2])) / float(env.dt)
    assert float(m["z_velocity"]) == pytest.approx(dz, rel=1e-5, abs=1e-5)


def test_stock_reward_equals_the_brax_formula(rollout):
    env, states, actions = rollout
    reward_fn = compile_reward(TASK.stock_reward_source())
    for t in (1, len(states) - 1):
        for i in range(2):
            prev, cur = one(states[t - 1].pipeline_state, i), one(states[t].pipeline_state, i)
            action = np.asarray(actions[t - 1][i])
            x_velocity = (float(cur.x.pos[0, 0]) - float(prev.x.pos[0, 0])) / float(env.dt)
            by_hand = x_velocity + 1.0 - 1e-3 * float(np.sum(action**2))
            assert float(states[t].reward[i]) == pytest.approx(by_hand, rel=1e-5, abs=1e-5)
            metrics = TASK.metrics(prev, cur, actions[t - 1][i], env.dt)
            reward, components = reward_fn(states[t].obs[i], actions[t - 1][i], actions[t - 2][i] if t > 1
                                           else jp.zeros(6), env.dt, metrics)
            assert float(reward) == pytest.approx(by_hand, rel=1e-5, abs=1e-5)
            assert float(components["ctrl"]) == pytest.approx(-1e-3 * float(np.sum(action**2)), rel=1e-5)
            assert float(states[t].metrics["reward/forward"][i]) == pytest.approx(x_velocity, rel=1e-5, abs=1e-5)


# Appendix D's D2C walker reward, written against the documented metrics only (KeyError otherwise).
APPENDIX_D_REWARD = '''
def compute_reward(obs, action, prev_action, dt, metrics):
    u = jp.exp(-(metrics["pitch"] / 0.6) ** 2)
    h = jp.exp(-((metrics["torso_height"] - 1.15) / 0.35) ** 2)
    progress = metrics["x_velocity"] * jp.tanh(0.6 * u + 0.4 * h)
    c = jp.mean(action ** 2)
    s_m = jp.mean((action - prev_action) ** 2) / dt
    p_r = (metrics["pitch_rate"] / 3.0) ** 2
    b = (metrics["z_velocity"] / 1.5) ** 2
    f = jp.mean(metrics["foot_joint_velocities"] ** 2)
    return progress + 0.15 * u * h - 0.004 * c - 0.0025 * s_m - 0.02 * p_r - 0.02 * b - 0.0015 * f
'''


def test_appendix_d_reward_is_expressible_from_the_metrics(rollout):
    env, states, actions = rollout
    prev, cur = one(states[-2].pipeline_state, 0), one(states[-1].pipeline_state, 0)
    metrics = TASK.metrics(prev, cur, actions[-1][0], env.dt)
    args = (states[-1].obs[0], actions[-1][0], actions[-2][0], env.dt, metrics)
    reward = float(compile_reward(APPENDIX_D_REWARD)(*args))
    assert np.isfinite(reward)
    # The shipped transcription (shared/rewards/programs/walker2d_paper.py) must agree with this one.
    shipped, _ = split_reward(compile_reward(shipped_source("walker2d", "paper"))(*args))
    assert float(shipped) == pytest.approx(reward, rel=1e-5, abs=1e-6)
