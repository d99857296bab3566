"""Ant: a quadruped with a spherical torso and four three-segment legs (10 parameters)."""

from __future__ import annotations

import math
from types import MappingProxyType

import jax
import jax.numpy as jp
from lxml import etree

from shared.design_space import FLOOR_CLEARANCE, DesignIssue, DesignSpace, Parameter, segment_length
from shared.mjcf import floor_and_light, sub, tracking_camera, visual_assets
from shared.tasks.base import MetricSpec, ObsField, PhysicsSettings, Task, profiles

# Legs in stock order, with the sign pattern of their x/y offsets and the hinge joint numbers.
LEGS = (
    ("front_left_leg", +1, +1, 1, "left_leg_geom", "left_ankle_geom"),
    ("front_right_leg", -1, +1, 2, "right_leg_geom", "right_ankle_geom"),
    ("back_leg", -1, -1, 3, "back_leg_geom", "third_ankle_geom"),
    ("right_back_leg", +1, -1, 4, "rightback_leg_geom", "fourth_ankle_geom"),
)
# The shin capsules end the legs (the reference has no foot spheres): their floor contacts are the feet's.
SHIN_GEOMS = tuple(leg[5] for leg in LEGS)
# The stock initial pose bends every ankle by 1 rad (Brax's init_qpos).
ANKLE_INIT = 1.0
HEALTHY_Z = (0.2, 1.0)


# The reference: RK4 at 0.02 s (its model file), 5 frames, and its env class's run-time overrides (Newton,
# 1 iteration, 4 line-search steps, Euler damping off); fast: explicit Euler, only the shins collide.
ANT_PHYSICS = profiles(
    PhysicsSettings(n_frames=5, timestep=0.02, iterations=1, ls_iterations=4, solver="Newton",
                    disable_eulerdamp=True, integrator="RK4", contacts="all"),
    integrator="Euler", contacts="feet")


class AntDesignSpace(DesignSpace):
    task = "ant"
    physics_profiles = ANT_PHYSICS
    parameters = (
        Parameter("p1", "torso sphere radius", "m", 0.05, 1.0),
        Parameter("p2", "leg attachment x-offset from the torso centre (hip capsule end)", "m", 0.05, 0.8),
        Parameter("p3", "leg attachment y-offset from the torso centre (hip capsule end)", "m", 0.05, 0.8),
        Parameter("p4", "thigh segment x-extent from the attachment point", "m", 0.05, 0.8),
        Parameter("p5", "thigh segment y-extent from the attachment point", "m", 0.05, 0.8),
        Parameter("p6", "shin segment x-extent from the thigh end", "m", 0.05, 1.5),
        Parameter("p7", "shin segment y-extent from the thigh end", "m", 0.05, 1.5),
        Parameter("p8", "hip (attachment) capsule radius", "m", 0.01, 0.3),
        Parameter("p9", "thigh capsule radius", "m", 0.01, 0.3),
        Parameter("p10", "shin capsule radius", "m", 0.01, 0.3),
    )
    default = (0.25, 0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.08, 0.08, 0.08)
    initial_joint_angles = {f"ankle_{n}": ANKLE_INIT * sx for _, sx, _, n, *_ in LEGS}

    @staticmethod
    def ankle_axis(sx: int, sy: int) -> tuple[float, float, float]:
        """The reference's fixed ankle axis, (-1, 1, 0) for the front-left and back-left legs and (1, 1, 0)
        for the other two, whatever the thigh's direction (the stock model's, for its diagonal thighs)."""
        return (float(-sx * sy), 1.0, 0.0)

    @staticmethod
    def initial_drop(v: tuple[float, ...]) -> float:
        """How far below the torso centre the foot's lowest point sits in the initial pose.

        Each ankle turns its shin (a, b) by 1 rad about the horizontal axis (-sx*sy, 1, 0)/sqrt(2): by
        Rodrigues' formula the shin's end drops by (a + b) sin(1)/sqrt(2) on every leg, plus its radius.
        """
        return (v[5] + v[6]) / math.sqrt(2.0) * math.sin(ANKLE_INIT) + v[9]

    def start_height(self, v: tuple[float, ...]) -> float:
        return max(v[0], v[7], v[8], self.initial_drop(v)) + FLOOR_CLEARANCE

    def geometric_issues(self, v: tuple[float, ...]) -> list[DesignIssue]:
        issues = self.positive(v, range(10))
        if issues:
            return issues
        issues += self.radius_below_length(v, 7, segment_length(v[1], v[2]), "hip capsule")
        issues += self.radius_below_length(v, 8, segment_length(v[3], v[4]), "thigh")
        issues += self.radius_below_length(v, 9, segment_length(v[5], v[6]), "shin")
        z0 = self.start_height(v)
        if not HEALTHY_Z[0] <= z0 <= HEALTHY_Z[1]:
            issues.append(DesignIssue(
                param="p6", value=v[5], rule="starts_healthy",
                message=f"resting on the floor the torso centre would start at z = {z0:.3f} m, outside the ant's "
                        f"healthy range [{HEALTHY_Z[0]}, {HEALTHY_Z[1]}] m, so every episode would end at once; "
                        f"shorten the shin (p6, p7) or shrink the radii (p1, p8..p10)"))
        return issues

    def build(self, v: tuple[float, ...], physics: PhysicsSettings) -> etree._Element:
        r_torso, ax, ay, tx, ty, sx_, sy_, r_hip, r_thigh, r_shin = v
        root = etree.Element("mujoco", model="ant")
        sub(root, "compiler", angle="degree", coordinate="local", inertiafromgeom="true")
        physics.add_option(root)
        default = sub(root, "default")
        sub(default, "joint", armature="1", damping="1", limited="true")
        # As the reference: every geom collides with the floor (contype 1, conaffinity 0), margin 0.01.
        sub(default, "geom", contype="1" if physics.all_collide else "0", conaffinity="0", condim="3",
            density="5.0", friction="1 0.5 0.5", margin="0.01", rgba="0.4 0.33 0.26 1.0")
        visual_assets(root)
        world = sub(root, "worldbody")
        floor_and_light(world)
        torso = sub(world, "body", name="torso", pos=(0.0, 0.0, 0.0))
        tracking_camera(torso)
        sub(torso, "geom", name="torso_geom", pos="0 0 0", size=(r_torso,), type="sphere")
        sub(torso, "joint", armature="0", damping="0", limited="false", margin="0.01", name="root", pos="0 0 0",
            type="free")
        for leg, sx, sy, n, thigh_geom, shin_geom in LEGS:
            hip = (sx * ax, sy * ay, 0.0)
            thigh = (sx * tx, sy * ty, 0.0)
            shin = (sx * sx_, sy * sy_, 0.0)
            # The right-hand-side legs (x < 0) use a negative range, exactly as the reference writes them.
            ankle_range = "30 70" if sx > 0 else "-70 -30"
            body = sub(torso, "body", name=leg, pos="0 0 0")
            sub(body, "geom", fromto=(0.0, 0.0, 0.0, *hip), name=f"aux_{n}_geom", size=(r_hip,), type="capsule")
            aux = sub(body, "body", name=f"aux_{n}", pos=hip)
            sub(aux, "joint", axis="0 0 1", name=f"hip_{n}", pos="0 0 0", range="-30 30", type="hinge")
            sub(aux, "geom", fromto=(0.0, 0.0, 0.0, *thigh), name=thigh_geom, size=(r_thigh,), type="capsule")
            lower = sub(aux, "body", pos=thigh)
            sub(lower, "joint", axis=self.ankle_axis(sx, sy), name=f"ankle_{n}", pos="0 0 0", range=ankle_range,
                type="hinge")
            sub(lower, "geom", fromto=(0.0, 0.0, 0.0, *shin), name=shin_geom, size=(r_shin,), type="capsule",
                **({} if physics.all_collide else {"contype": "1"}))
        actuator = sub(root, "actuator")
        for n in (4, 1, 2, 3):  # the stock actuator order
            for joint in (f"hip_{n}", f"ankle_{n}"):
                sub(actuator, "motor", ctrllimited="true", ctrlrange="-1.0 1.0", joint=joint, gear="150")
        return root


def _up_z(quat: jax.Array) -> jax.Array:
    """z-component of the torso's up axis for a (w, x, y, z) quaternion."""
    q = quat / jp.linalg.norm(quat)
    return 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)


class AntTask(Task):
    name = "ant"
    title = "Ant"
    paper_training = MappingProxyType(dict(algorithm="ppo", num_timesteps=8_000_000, episode_length=450, action_repeat=1, discounting=0.97,
                          reward_scaling=25.0, learning_rate=3e-4, num_envs=256, batch_size=512, unroll_length=5,
                          num_minibatches=8, num_updates_per_batch=4, entropy_cost=0.01, num_evals=9))
    description = ("make the ant quadruped run forward, in the positive x direction, as fast and as far as "
                   "possible without falling over")
    design_space = AntDesignSpace()
    physics_profiles = ANT_PHYSICS
    episode_length = 450
    obs_fields = (
        ObsField(0, 1, "torso_z", "torso height above the floor (m)"),
        ObsField(1, 5, "torso_quat", "torso orientation quaternion (w, x, y, z)"),
        ObsField(5, 13, "joint_angles", "hinge angles (rad) in body order: hip_1, ankle_1 (front left), "
                                        "hip_2, ankle_2 (front right), hip_3, ankle_3 (back left), hip_4, "
                                        "ankle_4 (back right)"),
        ObsField(13, 16, "torso_velocity", "torso linear velocity (vx, vy, vz) in the world frame (m/s)"),
        ObsField(16, 19, "torso_angular_velocity", "torso angular velocity (rad/s) in the torso frame"),
        ObsField(19, 27, "joint_velocities", "hinge angular velocities (rad/s), same order as joint_angles"),
    )
    metric_specs = (
        MetricSpec("forward_reward", (), "stock forward term: torso x velocity (m/s)"),
        MetricSpec("healthy_reward", (), "stock survival bonus: 1.0 per step while healthy"),
        MetricSpec("ctrl_cost", (), "stock control cost 0.5 * sum(action**2)"),
        MetricSpec("x_velocity", (), "torso velocity along x, forward (m/s)"),
        MetricSpec("y_velocity", (), "torso velocity along y, sideways (m/s)"),
        MetricSpec("z_velocity", (), "torso vertical velocity (m/s)"),
        MetricSpec("torso_height", (), "torso centre height above the floor (m)"),
        MetricSpec("up_z", (), "z-component of the torso's up axis: 1 upright, 0 on its side, -1 upside down"),
        MetricSpec("quat_norm", (), "norm of the torso quaternion (1 for a valid orientation)"),
        MetricSpec("angular_velocity", (3,), "torso angular velocity (wx, wy, wz) in the world frame (rad/s)"),
        MetricSpec("joint_angles", (8,), "hinge angles (rad), body order hip_1, ankle_1, ..., hip_4, ankle_4"),
        MetricSpec("joint_velocities", (8,), "hinge angular velocities (rad/s), same order"),
        MetricSpec("foot_contact", (4,), "1.0 where a leg's shin (its last segment) touches the floor: "
                                         "front-left, front-right, back-left, back-right"),
    )
    root_z_qpos = 2
    render_azimuth = 135.0
    render_elevation = -25.0
    stock_xml = "ant.xml"
    published_best = (0.25, 0.45, 0.65, 0.4, 0.35, 0.3, 0.25, 0.14, 0.17, 0.13)
    foot_geoms = SHIN_GEOMS

    def observation(self, state) -> jax.Array:
        return jp.concatenate([state.q[2:], state.qd])

    def metrics(self, prev, state, action: jax.Array, dt: float) -> dict[str, jax.Array]:
        velocity = (state.x.pos[0] - prev.x.pos[0]) / dt
        return {
            "forward_reward": velocity[0],
            "healthy_reward": jp.array(1.0),
            "ctrl_cost": 0.5 * jp.sum(jp.square(action)),
            "x_velocity": velocity[0],
            "y_velocity": velocity[1],
            "z_velocity": velocity[2],
            "torso_height": state.x.pos[0, 2],
            "up_z": _up_z(state.q[3:7]),
            "quat_norm": jp.linalg.norm(state.q[3:7]),
            "angular_velocity": state.xd.ang[0],
            "joint_angles": state.q[7:],
            "joint_velocities": state.qd[6:],
            "foot_contact": self.foot_contact(state),
        }

    def uprightness(self, state) -> jax.Array:
        return _up_z(state.q[3:7])

    def is_healthy(self, state) -> jax.Array:
        z = state.x.pos[0, 2]
        return (z >= HEALTHY_Z[0]) & (z <= HEALTHY_Z[1])


ANT = AntTask()
