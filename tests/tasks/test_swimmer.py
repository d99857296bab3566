"""Swimmer only: stock equivalence, the RK4 deviation, the published segments, its planar score and segment rates
(test_never_terminating.py holds the checks it shares with the half-cheetah)."""

from __future__ import annotations

from importlib import resources

import mujoco
import numpy as np
import pytest
from model_helpers import assert_stock_parts, compiled_design, local_capsule_ends, mujoco_warnings
from task_cases import rollout_with_env_keys

from shared.design_space import FLOOR_CLEARANCE
from shared.tasks.swimmer import SWIMMER

TASK = SWIMMER
DEFAULT = TASK.design_space.default


@pytest.fixture(scope="module")
def stock() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(resources.files("brax") / "envs/assets/swimmer.xml"))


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
def test_default_vector_is_the_stock_segments(stock):
    lengths, radii = [], []
    for g in range(1, stock.ngeom):  # torso, mid, back capsules in body order
        a, b = local_capsule_ends(stock, g)
        lengths.append(float(np.linalg.norm(b - a)))
        radii.append(float(stock.geom_size[g, 0]))
    assert lengths + radii == pytest.approx(list(DEFAULT), abs=1e-12)
    assert TASK.summary()["default"] == [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]


def test_default_equals_stock(stock):
    model = compiled_design(TASK, DEFAULT)
    assert_stock_parts(model, stock)
    # Everything else of the robot is the stock's too, but for the floor rule's lift (see "Deviation").
    np.testing.assert_allclose(model.body_pos[2:], stock.body_pos[2:], atol=1e-12)
    np.testing.assert_allclose(model.geom_pos[1:], stock.geom_pos[1:], atol=1e-12)
    for field in ("body_ipos", "body_inertia", "jnt_type", "jnt_axis", "jnt_pos", "jnt_range", "jnt_limited",
                  "dof_armature", "dof_damping", "actuator_gear", "actuator_ctrlrange", "geom_type", "geom_contype",
                  "geom_conaffinity"):
        np.testing.assert_allclose(getattr(model, field), getattr(stock, field), atol=1e-9, err_msg=field)
    for option in ("timestep", "solver", "density", "viscosity"):
        assert getattr(model.opt, option) == getattr(stock.opt, option), option
    # The reference keeps MuJoCo's default solver iterations (Brax's copy sets its own).
    assert (model.opt.iterations, model.opt.ls_iterations) == (100, 50)
    # The physics deviations, the reference's: RK4 where Brax's copy falls back to Euler, and condim 1 on the
    # robot's geoms (3 in Brax's copy; nothing of the swimmer collides in either, docs/physics.md).
    assert stock.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert list(stock.geom_condim[1:]) == [3, 3, 3] and list(model.geom_condim[1:]) == [1, 1, 1]
    assert model.geom_condim[0] == stock.geom_condim[0] == 3  # the floor


def test_floor_rule_places_the_swimmer_just_above_the_floor():
    model = compiled_design(TASK, DEFAULT)
    assert model.geom_pos[0, 2] == 0.0  # floor at z = 0, where the floor rule measures from
    assert model.body_pos[1, 2] == pytest.approx(0.1 + FLOOR_CLEARANCE, abs=1e-12)


# ---- the published best design ----------------------------------------------------------------
def test_published_best_segments_in_the_stock_layout():
    best = TASK.published_best
    model = compiled_design(TASK, best)
    lengths = [float(np.linalg.norm(np.subtract(*local_capsule_ends(model, g)))) for g in range(1, 4)]
    assert lengths == pytest.approx(best[:3], abs=1e-12)
    assert model.geom_size[1:, 0] == pytest.approx(best[3:], abs=1e-12)
    # rot2 half a mid segment ahead of the root, rot3 one mid segment behind rot2 (stock layout).
    np.testing.assert_allclose(model.body_pos[2], [0.17, 0, 0], atol=1e-12)
    np.testing.assert_allclose(model.body_pos[3], [-0.34, 0, 0], atol=1e-12)


def test_published_best_needs_rk4():
    """The reason for the integrator deviation: Euler diverges on the published design, RK4 does not."""
    with mujoco_warnings() as caught:
        model = compiled_design(TASK, TASK.published_best)
        assert not diverges(model)
        assert caught == []
        model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        assert diverges(model)
    assert any("unstable" in w for w in caught)


# ---- reset noise, the planar score and the segment rates in the env --------------------------------
def test_reset_noise_is_stock_and_the_score_planar(stock_env):
    rollout = rollout_with_env_keys(stock_env, "swimmer")
    first, states = rollout.states[0], rollout.trajectory
    # Stock reset noise: uniform +-0.1 on every position and velocity (no height slider to protect).
    assert (np.abs(np.asarray(first.pipeline_state.q)) <= 0.1).all()
    assert (np.abs(np.asarray(first.pipeline_state.qd)) <= 0.1).all()
    # The swimmer's score is planar: its 3-D variant ignores the raised height.
    np.testing.assert_allclose(states.metrics["distance_3d"], states.metrics["distance_2d"], rtol=1e-6)
    assert float(states.metrics["distance_2d"][0, -1]) == pytest.approx(
        float(np.linalg.norm(np.asarray(states.pipeline_state.x.pos[0, -1, 0, :2]))), rel=1e-5)


def test_metrics_read_the_segment_rates_and_the_sideways_velocity(stock_env):
    rollout = rollout_with_env_keys(stock_env, "swimmer")
    steps = len(rollout.actions)
    metrics = rollout.metrics(TASK, steps, 1)
    prev, last, _ = rollout.transition(steps, 1)
    qd = np.asarray(last.qd)
    np.testing.assert_allclose(metrics["segment_angular_velocities"],
                               [qd[2], qd[2] + qd[3], qd[2] + qd[3] + qd[4]], rtol=1e-5, atol=1e-6)
    assert float(metrics["heading_rate"]) == pytest.approx(float(qd[2]))
    assert float(metrics["y_velocity"]) == pytest.approx((float(last.q[1]) - float(prev.q[1])) / float(rollout.env.dt),
                                                         rel=1e-4, abs=1e-5)
