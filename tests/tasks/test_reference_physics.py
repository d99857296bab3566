"""The MJCF we generate for the published best designs has the reference's physics, setting by setting.

The facts below were read from the authors' published model templates (their design generator
and assets, github.com/kevinxqiu/debate2create, 2026-12-18) and their env classes' run-time
overrides (only the ant's: Newton, 1 iteration, 4 line-search steps, Euler damping off); see
docs/physics.md. MuJoCo's defaults where the reference sets nothing: Newton, 100 iterations, 50
line-search steps, Euler damping on.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from shared.tasks import get_task
from tests.tasks.model_helpers import compiled_design

RK4, EULER = int(mujoco.mjtIntegrator.mjINT_RK4), int(mujoco.mjtIntegrator.mjINT_EULER)
NEWTON = int(mujoco.mjtSolver.mjSOL_NEWTON)
EULERDAMP = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)

# task: (integrator, timestep, solver, iterations, ls_iterations, eulerdamp disabled)
OPTIONS = {
    "ant": (RK4, 0.02, NEWTON, 1, 4, True),
    "hopper": (RK4, 0.002, NEWTON, 100, 50, False),
    "walker2d": (RK4, 0.002, NEWTON, 100, 50, False),
    "swimmer": (RK4, 0.01, NEWTON, 100, 50, False),
    "half_cheetah": (EULER, 0.01, NEWTON, 100, 50, False),
}
# task: (contype, conaffinity, condim, margin) of every robot geom
CONTACT = {
    "ant": (1, 0, 3, 0.01),
    "hopper": (1, 1, 1, 0.001),
    "walker2d": (1, 0, 3, 0.0),
    "swimmer": (0, 0, 1, 0.0),
    "half_cheetah": (1, 0, 3, 0.0),
}
# Sliding friction per geom name (all other robot geoms: the task's default below).
FRICTION = {
    "ant": ({}, 1.0),
    "hopper": ({"foot_geom": 2.0}, 0.9),
    "walker2d": ({"foot_geom": 1.9, "foot_left_geom": 1.9}, 0.9),
    "half_cheetah": ({}, 0.4),
}
ANT_GEOMS = ["floor", "torso_geom", "aux_1_geom", "left_leg_geom", "left_ankle_geom", "aux_2_geom", "right_leg_geom",
             "right_ankle_geom", "aux_3_geom", "back_leg_geom", "third_ankle_geom", "aux_4_geom",
             "rightback_leg_geom", "fourth_ankle_geom"]


def robot_geoms(model: mujoco.MjModel) -> list[int]:
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_options_are_the_reference_ones(name):
    task = get_task(name)
    model = compiled_design(task, task.published_best)
    integrator, timestep, solver, iterations, ls_iterations, no_eulerdamp = OPTIONS[name]
    assert model.opt.integrator == integrator
    assert model.opt.timestep == pytest.approx(timestep)
    assert (model.opt.solver, model.opt.iterations, model.opt.ls_iterations) == (solver, iterations, ls_iterations)
    assert bool(model.opt.disableflags & EULERDAMP) is no_eulerdamp
    if name == "swimmer":
        assert (model.opt.density, model.opt.viscosity) == (4000.0, 0.1)


@pytest.mark.parametrize("name", sorted(CONTACT))
def test_every_robot_geom_has_the_reference_contact_flags(name):
    task = get_task(name)
    model = compiled_design(task, task.published_best)
    contype, conaffinity, condim, margin = CONTACT[name]
    floor = model.geom("floor").id
    for g in robot_geoms(model):
        label = f"{name} geom {model.geom(g).name or g}"
        assert (model.geom_contype[g], model.geom_conaffinity[g], model.geom_condim[g]) == (
            contype, conaffinity, condim), label
        assert model.geom_margin[g] == pytest.approx(margin), label
        collides_with_floor = bool(model.geom_contype[g] & model.geom_conaffinity[floor]) or bool(
            model.geom_contype[floor] & model.geom_conaffinity[g])
        assert collides_with_floor is (name != "swimmer"), label


@pytest.mark.parametrize("name", sorted(FRICTION))
def test_frictions_are_the_reference_ones(name):
    task = get_task(name)
    model = compiled_design(task, task.published_best)
    special, default = FRICTION[name]
    for g in robot_geoms(model):
        geom = model.geom(g).name
        assert model.geom_friction[g, 0] == pytest.approx(special.get(geom, default)), geom
    if name == "ant":
        assert all(model.geom_friction[g].tolist() == pytest.approx([1.0, 0.5, 0.5]) for g in robot_geoms(model))


def test_the_ant_has_no_foot_spheres_and_fixed_ankle_axes():
    task = get_task("ant")
    model = compiled_design(task, task.published_best)
    assert [model.geom(g).name for g in range(model.ngeom)] == ANT_GEOMS
    s = 1 / math.sqrt(2)
    axes = {"ankle_1": (-s, s, 0), "ankle_2": (s, s, 0), "ankle_3": (-s, s, 0), "ankle_4": (s, s, 0)}
    ranges = {"ankle_1": (30, 70), "ankle_2": (-70, -30), "ankle_3": (-70, -30), "ankle_4": (30, 70)}
    for joint, axis in axes.items():
        np.testing.assert_allclose(model.joint(joint).axis, axis, atol=1e-9, err_msg=joint)
        np.testing.assert_allclose(np.degrees(model.jnt_range[model.joint(joint).id]), ranges[joint], atol=1e-9)
    for n in (1, 2, 3, 4):
        np.testing.assert_allclose(model.joint(f"hip_{n}").axis, (0, 0, 1), atol=1e-12)


@pytest.mark.parametrize("name", ["hopper", "walker2d"])
def test_the_torso_frame_and_root_joints_sit_at_the_torso_top(name):
    task = get_task(name)
    v = task.published_best
    model = compiled_design(task, v)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    torso = model.body("torso").id
    geom = model.geom("torso_geom").id
    # The torso capsule hangs from the frame's origin: its centre half its length (p1 - p2) below it.
    np.testing.assert_allclose(model.geom_pos[geom], (0, 0, -(v[0] - v[1]) / 2), atol=1e-9)
    for joint in ("rootx", "rootz", "rooty"):
        np.testing.assert_allclose(model.jnt_pos[model.joint(joint).id], (0, 0, 0), atol=1e-12)
        assert model.jnt_bodyid[model.joint(joint).id] == torso
    # The height the termination reads is the top's: p1 lifted by the floor rule, the hip p1 - p2 below it.
    top = data.xpos[torso, 2]
    thigh = data.xpos[model.body("thigh").id, 2]
    assert top - thigh == pytest.approx(v[0] - v[1], abs=1e-9)
    assert task.design_space.start_height(v) == pytest.approx(top, abs=1e-9)
    for joint in ("thigh_joint", "leg_joint", "foot_joint"):
        np.testing.assert_allclose(model.joint(joint).axis, (0, -1, 0), atol=1e-12)


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_the_fast_profile_differs_only_in_its_documented_settings(name):
    task = get_task(name)
    ref = compiled_design(task, task.published_best)
    fast = compiled_design(task, task.published_best, "fast")
    for field in ("body_mass", "body_pos", "geom_size", "geom_friction", "geom_margin", "jnt_axis", "jnt_range",
                  "dof_damping", "dof_armature", "actuator_gear", "key_qpos"):
        np.testing.assert_allclose(getattr(fast, field), getattr(ref, field), atol=1e-12, err_msg=field)
    assert fast.opt.timestep == ref.opt.timestep
    settings = task.physics_for("fast")
    assert fast.opt.iterations == (settings.iterations or 100)
    if name != "swimmer":  # the swimmer has nothing colliding in either profile
        colliding = [g for g in robot_geoms(fast) if fast.geom_contype[g]]
        assert 0 < len(colliding) < len(robot_geoms(fast))


def test_an_unknown_profile_is_refused_with_the_choices():
    task = get_task("hopper")
    with pytest.raises(ValueError, match=r"unknown physics profile 'slow'; choose one of: reference, fast"):
        task.design_space.to_xml(task.design_space.default, "slow")
