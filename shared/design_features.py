"""Physical features of a design at its initial pose, for critiques and judges.

Mass, centre-of-mass height, support width and the distal/proximal limb-length ratio, computed
with MuJoCo from the validated MJCF (never from an invalid vector).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel

from shared.tasks.base import Task


class DesignFeatures(BaseModel):
    total_mass: float
    com_height: float
    support_width: float
    limb_ratio: float | None

    def as_context(self) -> dict:
        return self.model_dump()


def _capsule_length(model, g: int) -> float:
    import mujoco

    return 2.0 * float(model.geom_size[g][1]) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0


def design_features(task: Task, params: Sequence[float]) -> DesignFeatures:
    import mujoco

    model = mujoco.MjModel.from_xml_string(task.design_space.to_xml(params))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    total_mass = float(model.body_mass[1:].sum())
    com_height = float(data.subtree_com[1][2])

    # Support: the horizontal span of the geoms touching (within 3 cm of) the lowest point.
    lows, points = [], []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
        half = model.geom_size[g][1] if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0
        for end in (data.geom_xpos[g] + half * axis, data.geom_xpos[g] - half * axis):
            lows.append(end[2] - model.geom_size[g][0])
            points.append(end)
    lows_a, points_a = np.array(lows), np.array(points)
    ground = points_a[lows_a <= lows_a.min() + 0.03]
    span = ground.max(axis=0) - ground.min(axis=0)
    planar = task.name != "ant"
    support_width = float(span[0] if planar else min(span[0], span[1]))

    # Limb ratio: along the kinematic chain of the first foot, last segment over first.
    limb_ratio = None
    if task.foot_geoms:
        body = model.geom_bodyid[model.geom(task.foot_geoms[0]).id]
        chain = []
        while body > 1:  # up to (not including) the torso
            lengths = [_capsule_length(model, g) for g in range(model.ngeom) if model.geom_bodyid[g] == body]
            if max(lengths, default=0.0) > 0:
                chain.append(max(lengths))
            body = model.body_parentid[body]
        if len(chain) >= 2 and chain[-1] > 0:
            limb_ratio = float(chain[0] / chain[-1])
    return DesignFeatures(total_mass=total_mass, com_height=com_height, support_width=max(support_width, 1e-3),
                          limb_ratio=limb_ratio)


def body_volume(task: Task, params: Sequence[float]) -> float:
    """Total volume of the robot's geoms (m³): capsules and spheres, the floor excluded."""
    import math

    import mujoco

    model = mujoco.MjModel.from_xml_string(task.design_space.to_xml(params))
    volume = 0.0
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        r, half = float(model.geom_size[g][0]), float(model.geom_size[g][1])
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:  # the ant's torso (it has no foot spheres)
            volume += (4.0 / 3.0) * math.pi * r**3
        elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            volume += math.pi * r**2 * 2.0 * half + (4.0 / 3.0) * math.pi * r**3
    return volume
