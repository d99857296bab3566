"""Half-cheetah only: stock equivalence, the published chain, torso and feet in the env (test_never_terminating.py
holds the checks it shares with the swimmer)."""

from __future__ import annotations

import math
from importlib import resources

import jax
import mujoco
import numpy as np
import pytest
from model_helpers import assert_stock_parts, compiled_design, local_capsule_ends, mujoco_warnings
from task_cases import one, rollout_with_env_keys

from shared.tasks.half_cheetah import HALF_CHEETAH

TASK = HALF_CHEETAH
DEFAULT = TASK.design_space.default


@pytest.fixture(scope="module")
def stock() -> mujoco.MjModel:
    with mujoco_warnings() as caught:
        model = mujoco.MjModel.from_xml_path(str(resources.files("brax") / "envs/assets/half_cheetah.xml"))
    # Why the template writes the 14 kg total as a density: MuJoCo deprecates the stock's settotalmass.
    assert any("settotalmass" in w for w in caught)
    return model


# ---- stock equivalence ------------------------------------------------------------------------
def test_default_vector_is_derived_from_the_stock_capsules(stock):
    """p1..p16 are the stock capsules' segments (pos -/+ half_length*axis), each started at its joint."""
    geom = {stock.geom(g).name: g for g in range(stock.ngeom)}
    torso_a, torso_b = local_capsule_ends(stock, geom["torso"])
    assert (min(torso_a[0], torso_b[0]), max(torso_a[0], torso_b[0])) == pytest.approx(DEFAULT[0:2], abs=1e-12)
    # The head starts at the torso's front end; its stock segment vector runs from the end nearer it.
    near, far = sorted(local_capsule_ends(stock, geom["head"]), key=lambda e: np.linalg.norm(e - [0.5, 0, 0]))
    assert (DEFAULT[1] + far[0] - near[0], far[2] - near[2]) == pytest.approx(DEFAULT[2:4], abs=1e-9)
    for k, name in enumerate(("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")):
        near, far = sorted(local_capsule_ends(stock, geom[name]), key=np.linalg.norm)  # nearer the joint first
        assert far[1] == near[1] == 0.0
        assert (far[0] - near[0], far[2] - near[2]) == pytest.approx(DEFAULT[4 + 2 * k:6 + 2 * k], abs=1e-9), name
    radii = [stock.geom_size[geom[n], 0] for n in ("torso", "head", "bthigh", "bshin", "bfoot", "fthigh", "fshin",
                                                   "ffoot")]
    assert radii == pytest.approx(DEFAULT[16:], abs=1e-12)


def test_default_masses_and_sizes_equal_stock(stock):
    # The fast profile is stock Brax's physics (4 iterations, only head, thighs and feet colliding);
    # the reference profile's settings are pinned by tests/tasks/test_reference_physics.py.
    with mujoco_warnings() as caught:
        model = compiled_design(TASK, DEFAULT, "fast")
    assert caught == []
    assert_stock_parts(model, stock)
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
    model = compiled_design(TASK, DEFAULT)
    joint_shift = np.linalg.norm(model.body_pos[2:] - stock.body_pos[2:], axis=1)
    assert joint_shift.max() < 0.028
    assert joint_shift[[0, 3]] == pytest.approx([0.0, 0.0], abs=1e-12)  # the hips stay at the torso's ends
    assert np.linalg.norm(model.body_ipos - stock.body_ipos, axis=1).max() < 0.020
    np.testing.assert_allclose(model.body_inertia[2:], stock.body_inertia[2:], rtol=1e-9)  # leg bodies unchanged
    np.testing.assert_allclose(model.body_inertia[1], stock.body_inertia[1], rtol=0.03)


# ---- the published best design ----------------------------------------------------------------
def test_published_best_chain_is_the_published_xmls():
    model = compiled_design(TASK, TASK.published_best)
    assert model.body_mass.sum() == pytest.approx(14.0, abs=1e-9)
    # Its chain is the published XML's: each joint at the end of its parent's capsule.
    body = {model.body(i).name: i for i in range(model.nbody)}
    np.testing.assert_allclose(model.body_pos[body["bthigh"]], [-0.55, 0, 0], atol=1e-12)
    np.testing.assert_allclose(model.body_pos[body["fshin"]], [0.22, 0, -0.14], atol=1e-12)
    np.testing.assert_allclose(model.body_pos[body["ffoot"]], [0.18, 0, -0.12], atol=1e-12)
    foot = model.geom("ffoot").id
    assert sorted(local_capsule_ends(model, foot), key=np.linalg.norm)[1] == pytest.approx([-0.2, 0, -0.08], abs=1e-9)
    assert model.geom_size[foot, 0] == pytest.approx(0.02)


# ---- the torso and the feet in the env -----------------------------------------------------------
def test_reset_noise_only_lifts_the_torso(stock_env):
    # Reset noise on the rootz slide only lifts: the torso never starts below its floor-rule height.
    first = rollout_with_env_keys(stock_env, "half_cheetah").states[0]
    assert (np.asarray(first.pipeline_state.q[:, 1]) >= 0.0).all()


def test_metrics_read_the_torso_and_the_feet(stock_env):
    rollout = rollout_with_env_keys(stock_env, "half_cheetah")
    steps = len(rollout.actions)
    metrics = rollout.metrics(TASK, steps, 0)
    _, last, _ = rollout.transition(steps, 0)
    assert float(metrics["pitch"]) == pytest.approx(float(last.q[2]))
    assert float(metrics["up_z"]) == pytest.approx(math.cos(float(last.q[2])), abs=1e-6)
    # rootz slides from the floor-rule starting height (the torso's pos). Brax's x lags q by one
    # physics substep (MJX computes kinematics before integrating), hence the loose tolerance.
    start_z = float(compiled_design(TASK, DEFAULT).body_pos[1, 2])
    assert float(metrics["torso_height"]) == float(last.x.pos[0, 2])
    assert float(metrics["torso_height"]) == pytest.approx(start_z + float(last.q[1]), abs=0.02)
    # The feet land within the rollout (the design starts FLOOR_CLEARANCE above the floor).
    contact = np.asarray(jax.vmap(TASK.foot_contact)(one(rollout.trajectory.pipeline_state, 0)))
    assert contact.shape == (steps, 2) and set(np.unique(contact)) == {0.0, 1.0}
    assert contact[:, 0].any() and contact[:, 1].any()
