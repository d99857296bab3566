"""Walker2d only: what it has beyond the hopper (test_planar_legged.py holds the checks both share)."""

from __future__ import annotations

import numpy as np
from task_cases import rollout_with_step_keys

from shared.tasks import get_task
from shared.tasks.walker2d import FOOT_DOFS, WALKER2D


def test_walker_shares_the_hopper_parameter_names():
    assert get_task("walker2d") is WALKER2D
    assert [p.name for p in WALKER2D.design_space.parameters] == [
        p.name for p in get_task("hopper").design_space.parameters]


def test_foot_joint_velocities_read_the_ankles(stock_env):
    rollout = rollout_with_step_keys(stock_env, "walker2d")
    _, cur, _ = rollout.transition(len(rollout.states) - 1, 0)
    metrics = rollout.metrics(WALKER2D, len(rollout.states) - 1, 0)
    np.testing.assert_allclose(metrics["foot_joint_velocities"], np.asarray(cur.qd)[list(FOOT_DOFS)], atol=1e-7)
    model = WALKER2D.default_model
    assert [model.joint(j).name for j in range(model.njnt)
            if model.jnt_dofadr[j] in FOOT_DOFS] == ["foot_joint", "foot_left_joint"]
