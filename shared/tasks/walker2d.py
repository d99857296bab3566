"""Walker2d: a planar biped, a torso on two identical legs (thigh, leg, foot), that walks forward (10 parameters).

The parameters are the hopper's (shared.tasks.hopper): p1..p4 the world heights of torso top, hip,
knee and ankle, the foot capsule from heel x = p6 to toe x = p5 at ankle height, radii p7..p10 of
torso, thigh, leg and foot; both legs share them, as in the stock model, where the legs overlap
in the sagittal plane. The stock walker's foot runs from the ankle (x = 0) to x = 0.2, so its
default is p5 = 0.2, p6 = 0.0; its radii are the hopper's. The template keeps the stock body
tree, names, joint axes and ranges, gears and Brax custom parameters; as the reference's template
writes them, both feet have friction 1.9, every geom collides with the floor (contype 1,
conaffinity 0: not with each other), and the torso frame sits at the torso top (see the hopper).
Physics: reference RK4 at 0.002 s with MuJoCo's default solver; fast Euler, 4 iterations, and
only the torso and the feet collide (stock Brax's contact set).

Deviation. As in the hopper, each foot body's frame origin is its ankle joint rather than the
stock's arbitrary (0.2, 0, 0) in world coordinates; anchors, geoms, masses and inertias are
identical in the world frame, only `x.pos` of the two foot bodies, which no metric reads, differs.
The floor rule starts the default torso top at z = 1.412 instead of the stock 1.45.
"""

from __future__ import annotations

from types import MappingProxyType

import jax
import jax.numpy as jp
from lxml import etree

from shared.mjcf import floor_and_light, sub, visual_assets
from shared.tasks.base import MetricSpec, PhysicsSettings, profiles
from shared.tasks.hopper import (
    HopperDesignSpace,
    PlanarLegTask,
    add_brax_custom,
    add_leg,
    add_torso,
    leg_chain_parameters,
    planar_metric_specs,
    planar_obs_fields,
)

# Stock Brax walker termination: torso (top) z in (0.8, 2) and |pitch| < 1 (no state-range guard).
HEALTHY_Z = (0.8, 2.0)
# qd indices of the two ankle (foot) hinges: rootx, rootz, rooty, thigh, leg, foot, thigh_left, ...
FOOT_DOFS = (5, 8)


WALKER2D_PHYSICS = profiles(
    PhysicsSettings(n_frames=4, timestep=0.002, integrator="RK4", contacts="all"),
    integrator="Euler", iterations=4, contacts="feet")
# Both feet of the reference's walker template (the stock model gave the right foot 0.9).
FOOT_FRICTION = "1.9 0.1 0.1"


class Walker2dDesignSpace(HopperDesignSpace):
    task = "walker2d"
    physics_profiles = WALKER2D_PHYSICS
    parameters = leg_chain_parameters(", both legs")
    default = (1.45, 1.05, 0.6, 0.1, 0.2, 0.0, 0.05, 0.05, 0.04, 0.06)
    healthy_z = HEALTHY_Z

    def build(self, v: tuple[float, ...], physics: PhysicsSettings) -> etree._Element:
        root = etree.Element("mujoco", model="walker2d")
        sub(root, "compiler", angle="radian", autolimits="true")
        default = sub(root, "default")
        sub(default, "joint", limited="true", armature="0.01", damping="0.1")
        sub(default, "geom", contype="1" if physics.all_collide else "0", conaffinity="0", friction="0.7 0.1 0.1",
            rgba="0.4 0.33 0.26 1.0")
        physics.add_option(root)
        add_brax_custom(root, {"constraint_limit_stiffness": "5000", "constraint_stiffness": "10000",
                               "constraint_ang_damping": "20", "vel_damping": "1", "ang_damping": "-0.05",
                               "spring_mass_scale": "0", "spring_inertia_scale": "1", "solver_maxls": "15",
                               "matrix_inv_iterations": "20"})
        visual_assets(root)
        world = sub(root, "worldbody")
        floor_and_light(world, size="40 40 40")
        torso = add_torso(world, v, friction="0.9 0.1 0.1", contype="1")
        foot = {} if physics.all_collide else {"contype": "1"}
        add_leg(torso, v, "", friction="0.9 0.1 0.1", foot_friction=FOOT_FRICTION, foot_attrs=foot)
        add_leg(torso, v, "_left", friction="0.9 0.1 0.1", foot_friction=FOOT_FRICTION, foot_attrs=foot)
        actuator = sub(root, "actuator")
        for joint in ("thigh_joint", "leg_joint", "foot_joint", "thigh_left_joint", "leg_left_joint",
                      "foot_left_joint"):
            sub(actuator, "motor", ctrlrange="-1.0 1.0", gear="100", joint=joint)
        return root


WALKER_JOINTS = ("thigh_joint, leg_joint, foot_joint (right hip, knee, ankle), thigh_left_joint, "
                 "leg_left_joint, foot_left_joint (left hip, knee, ankle)")


class Walker2dTask(PlanarLegTask):
    name = "walker2d"
    title = "Walker2D"
    paper_training = MappingProxyType(dict(algorithm="sac", num_timesteps=500_000, episode_length=1000, action_repeat=1, discounting=0.997,
                          reward_scaling=5.0, learning_rate=6e-4, num_envs=12, batch_size=48,
                          normalize_observations=True, min_replay_size=4096, max_replay_size=65_536,
                          grad_updates_per_step=3, max_devices_per_host=1))
    description = ("make the two-legged walker walk forward, in the positive x direction, as fast and as far as "
                   "possible without falling over")
    design_space = Walker2dDesignSpace()
    physics_profiles = WALKER2D_PHYSICS
    episode_length = 1000
    obs_fields = planar_obs_fields(WALKER_JOINTS, 6)
    metric_specs = (
        *planar_metric_specs(WALKER_JOINTS, 6, "right foot, left foot", 2, HEALTHY_Z),
        MetricSpec("foot_joint_velocities", (2,), "ankle (foot_joint, foot_left_joint) angular velocities "
                                                  "(rad/s): right, left"),
    )
    healthy_z = HEALTHY_Z
    foot_geoms = ("foot_geom", "foot_left_geom")
    stock_xml = "walker2d.xml"
    published_best = (1.18, 0.82, 0.38, 0.02, 0.22, -0.36, 0.09, 0.05, 0.03, 0.025)

    def metrics(self, prev, state, action: jax.Array, dt: float) -> dict[str, jax.Array]:
        return {**self.common_metrics(prev, state, action, dt),
                "foot_joint_velocities": state.qd[jp.array(FOOT_DOFS)]}


WALKER2D = Walker2dTask()
