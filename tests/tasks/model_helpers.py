"""MuJoCo helpers shared by the per-task tests: stock models, compiled designs, poses, geometry."""

from __future__ import annotations

import math
from importlib import resources

import mujoco
import numpy as np


def stock_model_of(task) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(resources.files("brax") / "envs/assets" / task.stock_xml))


def compiled_design(task, params) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(task.design_space.to_xml(params))


def names(model: mujoco.MjModel, kind: str, count: int) -> list[str]:
    return [getattr(model, kind)(i).name for i in range(count)]


def posed(model: mujoco.MjModel, keyframe: bool = True) -> mujoco.MjData:
    data = mujoco.MjData(model)
    if keyframe:
        mujoco.mj_resetDataKeyframe(model, data, model.key("init").id)
    mujoco.mj_kinematics(model, data)
    return data


def capsule_ends(model: mujoco.MjModel, data: mujoco.MjData, geom: str) -> tuple[np.ndarray, np.ndarray]:
    g = model.geom(geom).id
    axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g][1]
    return data.geom_xpos[g] + axis, data.geom_xpos[g] - axis


def lowest_robot_point(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    low = math.inf
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        a, b = capsule_ends(model, data, model.geom(g).name)
        low = min(low, a[2] - model.geom_size[g][0], b[2] - model.geom_size[g][0])
    return low


def with_values(default, **changes: object) -> list[object]:
    v: list[object] = list(default)
    for name, value in changes.items():
        v[int(name[1:]) - 1] = value
    return v
