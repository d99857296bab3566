"""MuJoCo helpers shared by the per-task tests: stock models, compiled designs, poses, geometry."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from importlib import resources

import mujoco
import numpy as np


def stock_model_of(task) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(resources.files("brax") / "envs/assets" / task.stock_xml))


def compiled_design(task, params, physics: str | None = None) -> mujoco.MjModel:
    """The compiled design under physics profile `physics` (None: the default, reference)."""
    return mujoco.MjModel.from_xml_string(task.design_space.to_xml(params, physics))


def names(model: mujoco.MjModel, kind: str, count: int) -> list[str]:
    return [getattr(model, kind)(i).name for i in range(count)]


ELEMENT_COUNTS = {"body": "nbody", "geom": "ngeom", "joint": "njnt", "actuator": "nu"}


def assert_stock_parts(model: mujoco.MjModel, stock: mujoco.MjModel) -> None:
    """The stock's bodies, geoms, joints and actuators, by name and in order, with its masses and geom sizes."""
    for kind, count in ELEMENT_COUNTS.items():
        assert names(model, kind, getattr(model, count)) == names(stock, kind, getattr(stock, count)), kind
    np.testing.assert_allclose(model.body_mass, stock.body_mass, atol=1e-6)
    np.testing.assert_allclose(model.geom_size, stock.geom_size, atol=1e-6)


def posed(model: mujoco.MjModel, keyframe: bool = True) -> mujoco.MjData:
    data = mujoco.MjData(model)
    if keyframe:
        mujoco.mj_resetDataKeyframe(model, data, model.key("init").id)
    mujoco.mj_kinematics(model, data)
    return data


def capsule_ends(model: mujoco.MjModel, data: mujoco.MjData, geom: str | int) -> tuple[np.ndarray, np.ndarray]:
    """A capsule's segment ends in the world frame; `geom` by name or id (the stock swimmer's are unnamed)."""
    g = model.geom(geom).id
    axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g][1]
    return data.geom_xpos[g] + axis, data.geom_xpos[g] - axis


def local_capsule_ends(model: mujoco.MjModel, geom: int) -> tuple[np.ndarray, np.ndarray]:
    """A capsule's segment ends in its body frame: pos -/+ half_length * axis."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[geom])
    axis = rot.reshape(3, 3)[:, 2]
    half = model.geom_size[geom, 1]
    return model.geom_pos[geom] - half * axis, model.geom_pos[geom] + half * axis


def lowest_robot_point(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    low = math.inf
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        a, b = capsule_ends(model, data, g)
        low = min(low, a[2] - model.geom_size[g][0], b[2] - model.geom_size[g][0])
    return low


def with_values(default, **changes: object) -> list[object]:
    v: list[object] = list(default)
    for name, value in changes.items():
        v[int(name[1:]) - 1] = value
    return v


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
