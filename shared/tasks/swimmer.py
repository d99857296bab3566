"""Swimmer: a three-link chain in a viscous fluid, moving in the horizontal plane (6 parameters).

p1..p3 are the lengths of the front (torso), mid and back segments, p4..p6 their capsule radii.
The chain lies along x, front segment ahead: the torso capsule runs from x = p2/2 + p1 to
x = p2/2, the first actuated joint (rot2) sits at x = p2/2, the mid capsule runs back p2 from it,
the second (rot3) sits at its end and the back capsule runs back p3 from there. The root joints
(slider1, slider2 along x and y, the rot hinge about z) sit, as in the stock model, at x = 0 of the
torso frame, half a mid-segment behind rot2; the torso position the score tracks is that point.
All segments have the stock density 1000 kg/m^3; the fluid (density 4000, viscosity 0.1), the joint
ranges (+-100 deg), armature and gears are the stock ones.

Deviation. Integration uses RK4, as the published reference's swimmer template and Gym's original
swimmer.xml do, where Brax's copy of the model falls back to MuJoCo's default Euler integrator.
The fluid's quadratic drag (density 4000, four times the swimmer's own) is a stiff velocity-dependent
force that Euler applies explicitly; at 0.01 s it diverges for light, thin designs: the published
best design's state turns non-finite within ten environment steps under Euler (MuJoCo and MJX
alike), while RK4 runs it stably (test_swimmer). MJX offers no implicit integrator with fluid
forces. RK4 does not make every design stable: some in-bounds designs with radii near 0.01 m still
diverge; the stability screen (shared.stability) refuses them before training.

The stock floor sits at z = -0.1 with the swimmer's body at z = 0, its radius-0.1 capsules just
touching it. Here, by the floor rule every design follows, the floor is at z = 0 and the swimmer is
raised until its thickest capsule clears it by FLOOR_CLEARANCE. The swimmer's geoms never collide
(contype = conaffinity = 0) and the fluid forces do not depend on height, so the motion is the same.
The published reference's template put the root joints at rot2 (the torso/mid joint) instead; the
stock placement is kept so that the default design's bodies, joints and geoms are the stock model's.
"""

from __future__ import annotations

from types import MappingProxyType

import jax
import jax.numpy as jp
from lxml import etree

from shared.design_space import DesignIssue, DesignSpace, Parameter
from shared.mjcf import floor_and_light, sub, tracking_camera, visual_assets
from shared.tasks.base import MetricSpec, ObsField, PhysicsSettings, Task, profiles

SEGMENTS = ("front (torso) segment", "mid segment", "back segment")
FLUID_DENSITY = "4000"
FLUID_VISCOSITY = "0.1"
# Reference: 4 frames of 0.01 s, RK4, MuJoCo's default solver (the reference sets none); nothing collides.
# The fast profile is the same: explicit Euler diverges under the fluid drag of thin designs (see
# "Deviation"), and stock Brax's 8 solver iterations were not measured faster (docs/physics.md).
SWIMMER_PHYSICS = profiles(PhysicsSettings(n_frames=4, timestep=0.01, integrator="RK4", contacts="all"))


class SwimmerDesignSpace(DesignSpace):
    task = "swimmer"
    physics_profiles = SWIMMER_PHYSICS
    parameters = (
        Parameter("p1", "front (torso) segment length", "m", 0.1, 3.0),
        Parameter("p2", "mid segment length", "m", 0.1, 3.0),
        Parameter("p3", "back segment length", "m", 0.1, 3.0),
        Parameter("p4", "front (torso) segment capsule radius", "m", 0.01, 0.5),
        Parameter("p5", "mid segment capsule radius", "m", 0.01, 0.5),
        Parameter("p6", "back segment capsule radius", "m", 0.01, 0.5),
    )
    default = (1.0, 1.0, 1.0, 0.1, 0.1, 0.1)

    def geometric_issues(self, v: tuple[float, ...]) -> list[DesignIssue]:
        issues = self.positive(v, range(6))
        if issues:
            return issues
        for k, segment in enumerate(SEGMENTS):
            issues += self.radius_below_length(v, 3 + k, v[k], segment)
        return issues

    def build(self, v: tuple[float, ...], physics: PhysicsSettings) -> etree._Element:
        l_front, l_mid, l_back, r_front, r_mid, r_back = v
        root = etree.Element("mujoco", model="swimmer")
        sub(root, "compiler", angle="degree", coordinate="local", inertiafromgeom="true")
        physics.add_option(root)
        option = root.find("option")
        option.set("density", FLUID_DENSITY)
        option.set("viscosity", FLUID_VISCOSITY)
        default = sub(root, "default")
        sub(default, "geom", conaffinity="0", condim="1", contype="0", material="geom", rgba="0.8 0.6 .4 1")
        sub(default, "joint", armature="0.1")
        visual_assets(root, texrepeat="30 30")
        world = sub(root, "worldbody")
        floor_and_light(world, size="40 40 0.1", rgba="0.8 0.9 0.8 1")
        torso = sub(world, "body", name="torso", pos=(0.0, 0.0, 0.0))
        tracking_camera(torso, pos="0 -3 3", xyaxes="1 0 0 0 1 1")
        joint_x = l_mid / 2  # rot2, half a mid segment ahead of the root as in the stock model
        sub(torso, "geom", density="1000", fromto=(joint_x + l_front, 0.0, 0.0, joint_x, 0.0, 0.0),
            size=(r_front,), type="capsule")
        sub(torso, "joint", axis="1 0 0", name="slider1", pos="0 0 0", type="slide")
        sub(torso, "joint", axis="0 1 0", name="slider2", pos="0 0 0", type="slide")
        sub(torso, "joint", axis="0 0 1", name="rot", pos="0 0 0", type="hinge")
        mid = sub(torso, "body", name="mid", pos=(joint_x, 0.0, 0.0))
        sub(mid, "geom", density="1000", fromto=(0.0, 0.0, 0.0, -l_mid, 0.0, 0.0), size=(r_mid,), type="capsule")
        sub(mid, "joint", axis="0 0 1", limited="true", name="rot2", pos="0 0 0", range="-100 100", type="hinge")
        back = sub(mid, "body", name="back", pos=(-l_mid, 0.0, 0.0))
        sub(back, "geom", density="1000", fromto=(0.0, 0.0, 0.0, -l_back, 0.0, 0.0), size=(r_back,),
            type="capsule")
        sub(back, "joint", axis="0 0 1", limited="true", name="rot3", pos="0 0 0", range="-100 100", type="hinge")
        actuator = sub(root, "actuator")
        for joint in ("rot2", "rot3"):
            sub(actuator, "motor", ctrllimited="true", ctrlrange="-1 1", gear="150.0", joint=joint)
        return root


class SwimmerTask(Task):
    name = "swimmer"
    title = "Swimmer"
    paper_training = MappingProxyType(dict(algorithm="ppo", num_timesteps=350_000, episode_length=600, action_repeat=1, discounting=0.97,
                          reward_scaling=5.0, learning_rate=3e-4, num_envs=128, batch_size=128, unroll_length=6,
                          num_minibatches=8, num_updates_per_batch=4, entropy_cost=0.001, num_evals=20))
    hypervolume_objectives = ("distance", "efficiency")  # stability is uninformative (Sec. 5.3)
    description = ("make the three-link swimmer swim forward through the fluid, in the positive x direction, "
                   "as fast and as far as possible")
    design_space = SwimmerDesignSpace()
    physics_profiles = SWIMMER_PHYSICS
    episode_length = 600
    obs_fields = (
        ObsField(0, 1, "heading", "torso (front segment) heading angle about z (rot hinge, rad); 0 faces +x"),
        ObsField(1, 3, "joint_angles", "hinge angles (rad): rot2 (front-mid), rot3 (mid-back)"),
        ObsField(3, 5, "torso_velocity", "torso velocity (vx, vy) in the world frame (slider1, slider2, m/s)"),
        ObsField(5, 6, "heading_rate", "torso angular velocity about z (rot hinge, rad/s)"),
        ObsField(6, 8, "joint_velocities", "hinge angular velocities (rad/s): rot2, rot3 (relative to the "
                                           "segment in front)"),
    )
    metric_specs = (
        MetricSpec("forward_reward", (), "stock forward term: torso x velocity (m/s)"),
        MetricSpec("ctrl_cost", (), "stock control cost 1e-4 * sum(action**2)"),
        MetricSpec("x_velocity", (), "torso velocity along x, forward (m/s)"),
        MetricSpec("y_velocity", (), "torso velocity along y, sideways (m/s)"),
        MetricSpec("heading", (), "torso (front segment) heading angle about z (rad), 0 faces +x"),
        MetricSpec("heading_rate", (), "torso angular velocity about z (rad/s); equals obs[5]"),
        MetricSpec("joint_angles", (2,), "hinge angles (rad): rot2, rot3"),
        MetricSpec("joint_velocities", (2,), "hinge angular velocities (rad/s), rot2, rot3, each relative to "
                                             "the segment in front; equal obs[6:8]"),
        MetricSpec("segment_angular_velocities", (3,), "absolute angular velocity about z (rad/s) of the "
                                                       "front, mid and back segments"),
    )
    # Stock Brax swimmer: uniform noise of +-0.1 on every position and velocity.
    reset_noise_pos = 0.1
    reset_noise_vel = 0.1
    reset_vel_gaussian = False
    stock_xml = "swimmer.xml"
    published_best = (0.3, 0.34, 0.92, 0.055, 0.028, 0.016)
    # The published score's 3-D variant is 2-D for the swimmer.
    score_3d_includes_height = False
    # The swimmer moves in the horizontal plane: picture it from above.
    render_elevation = -75.0

    def observation(self, state) -> jax.Array:
        # Stock Brax: every position but the two sliders, then every velocity.
        return jp.concatenate([state.q[2:], state.qd])

    def metrics(self, prev, state, action: jax.Array, dt: float) -> dict[str, jax.Array]:
        # As stock Brax: velocities from the slider positions (the torso frame's x, y).
        velocity = (state.q[:2] - prev.q[:2]) / dt
        return {
            "forward_reward": velocity[0],
            "ctrl_cost": 1e-4 * jp.sum(jp.square(action)),
            "x_velocity": velocity[0],
            "y_velocity": velocity[1],
            "heading": state.q[2],
            "heading_rate": state.qd[2],
            "joint_angles": state.q[3:],
            "joint_velocities": state.qd[3:],
            # The hinges are in series about parallel z axes, so absolute rates add up along the chain.
            "segment_angular_velocities": jp.cumsum(state.qd[2:]),
        }


SWIMMER = SwimmerTask()
