"""Hopper: a planar one-legged robot (torso, thigh, leg, foot) that hops forward (10 parameters).

The parameters are the stock model's own construction lines (Gym's hopper was written in world
coordinates): p1..p4 are the world heights of the torso top, hip, knee and ankle on the vertical
line x = 0, the foot is a horizontal capsule at ankle height from the heel x = p6 to the toe
x = p5, and p7..p10 are the capsule radii of torso, thigh, leg and foot. The template keeps the
stock body tree, names, joint axes and ranges, gears, frictions and Brax custom parameters; as in
the reference's template, the torso frame and its root joints (rootx, rootz, rooty) sit at the
torso top (p1), so the torso pitches about its top and the torso height that the termination and
the observation read is the top's height.

Deviation. The stock foot body's frame origin lies at an arbitrary point, (0.13, 0, 0) in world
coordinates, left over from Gym's global-coordinate XML; here the foot body's origin is its
joint, the ankle (0, 0, p4). Joint anchors, geom placements and orientations, masses and
inertias are identical in the world frame, so the dynamics are the stock's; only the foot body's
reported position `x.pos[3]`, which no metric reads, differs. The whole robot is also placed by
the framework's floor rule, so the default torso top starts at z = 1.412 (foot 2 mm above the
floor) rather than the stock 1.45 (foot 40 mm above it).

Physics (shared.tasks.base.PhysicsSettings): the reference profile is the reference's template,
RK4 at 0.002 s with MuJoCo's default solver (its env class overrides nothing), every geom
colliding (contype = conaffinity = 1, condim 1, margin 0.001); the fast profile integrates with
explicit Euler, 4 solver iterations, and only the foot collides.
"""

from __future__ import annotations

from types import MappingProxyType

import jax
import jax.numpy as jp
from lxml import etree

from shared.design_space import FLOOR_CLEARANCE, DesignIssue, DesignSpace, Parameter
from shared.mjcf import floor_and_light, sub, tracking_camera, visual_assets
from shared.tasks.base import MetricSpec, ObsField, PhysicsSettings, Task, profiles

# Stock Brax termination as the published code ran it: torso (top) z in (0.7, 2) and |pitch| < 1.
HEALTHY_Z = (0.7, 2.0)
HEALTHY_PITCH = 1.0
# Brax's hopper also ends the episode when any entry of (q[2:], qd) leaves (-100, 100): a blow-up guard.
STATE_LIMIT = 100.0
# Stock reset noise: uniform +-5e-3 on every q and qd (the height's noise only lifts, see Task).
RESET_NOISE = 5e-3
CTRL_COST_WEIGHT = 1e-3
# Stock Brax observation clips every velocity to this magnitude.
OBS_VELOCITY_CLIP = 10.0
# Stock joint ranges (radians): hip and knee flex one way only, the ankle +-45 degrees.
HIP_RANGE = "-2.61799 0"
KNEE_RANGE = "-2.61799 0"
ANKLE_RANGE = "-0.785398 0.785398"


# Reference: RK4 at 0.002 s, MuJoCo's default solver (Newton, 100 iterations, 50 line-search steps: the
# reference's env class sets none), every geom colliding. Fast: Euler, 4 iterations, feet-only contacts.
HOPPER_PHYSICS = profiles(
    PhysicsSettings(n_frames=4, timestep=0.002, integrator="RK4", contacts="all"),
    integrator="Euler", iterations=4, contacts="feet")


def leg_chain_parameters(legs: str) -> tuple[Parameter, ...]:
    """The ten parameters of a hopper-like body; `legs` names which legs share them."""
    return (
        Parameter("p1", "world z of the torso top", "m", 0.3, 3.0),
        Parameter("p2", f"world z of the hip: torso bottom and thigh top{legs}", "m", 0.2, 2.5),
        Parameter("p3", f"world z of the knee: thigh bottom and leg top{legs}", "m", 0.1, 2.0),
        Parameter("p4", f"world z of the ankle: leg bottom and foot height{legs}", "m", 0.01, 1.5),
        # The reference bounds ([0.01, 0.5] and [-0.8, -0.01]) would make the toe-ahead-of-heel rule
        # unreachable; they are widened so a foot may also sit wholly ahead of or behind the ankle.
        Parameter("p5", f"foot toe x, relative to the ankle (forward is +x){legs}", "m", -0.3, 0.5),
        Parameter("p6", f"foot heel x, relative to the ankle{legs}", "m", -0.8, 0.3),
        Parameter("p7", "torso capsule radius", "m", 0.01, 0.2),
        Parameter("p8", f"thigh capsule radius{legs}", "m", 0.01, 0.2),
        Parameter("p9", f"leg (shin) capsule radius{legs}", "m", 0.01, 0.2),
        Parameter("p10", f"foot capsule radius{legs}", "m", 0.01, 0.2),
    )


class HopperDesignSpace(DesignSpace):
    """Vertical torso/thigh/leg chain and a horizontal foot; also the base of the walker's space."""

    task = "hopper"
    physics_profiles = HOPPER_PHYSICS
    parameters = leg_chain_parameters("")
    default = (1.45, 1.05, 0.6, 0.1, 0.26, -0.13, 0.05, 0.05, 0.04, 0.06)
    healthy_z = HEALTHY_Z

    @staticmethod
    def torso_pivot(v: tuple[float, ...]) -> float:
        """World z of the torso frame, its top (p1), where the root joints sit (before the floor rule)."""
        return v[0]

    @staticmethod
    def lowest_point(v: tuple[float, ...]) -> float:
        """Lowest world z of the robot in its initial pose (all joints at zero), before the floor rule.

        Torso, thigh and leg are vertical capsules whose lower ends are the hip, knee and ankle; the
        foot is horizontal at ankle height.
        """
        return min(v[1] - v[6], v[2] - v[7], v[3] - v[8], v[3] - v[9])

    def start_height(self, v: tuple[float, ...]) -> float:
        """Torso-frame (top) height after the floor rule has lifted the lowest point to FLOOR_CLEARANCE."""
        return self.torso_pivot(v) - self.lowest_point(v) + FLOOR_CLEARANCE

    def geometric_issues(self, v: tuple[float, ...]) -> list[DesignIssue]:
        # Within the bounds this cannot fire; it guards the rule should the bounds ever be widened.
        issues = self.positive(v, range(6, 10))
        for upper, lower in ((0, 1), (1, 2), (2, 3)):
            if not v[upper] > v[lower]:
                hi, lo = self.parameters[upper], self.parameters[lower]
                issues.append(self._issue(
                    lower, v[lower], "monotone_z",
                    f"{lo.name} ({lo.meaning}) = {v[lower]:g} must be strictly below {hi.name} ({hi.meaning}) "
                    f"= {v[upper]:g}: the heights must decrease p1 > p2 > p3 > p4"))
        if not v[4] > v[5]:
            issues.append(self._issue(
                4, v[4], "foot_span",
                f"p5 (foot toe x) = {v[4]:g} must be greater than p6 (foot heel x) = {v[5]:g}: the toe is the "
                f"front (+x) end of the foot"))
        if issues:
            return issues
        issues += self.radius_below_length(v, 6, v[0] - v[1], "torso")
        issues += self.radius_below_length(v, 7, v[1] - v[2], "thigh")
        issues += self.radius_below_length(v, 8, v[2] - v[3], "leg")
        issues += self.radius_below_length(v, 9, v[4] - v[5], "foot")
        issues += self.start_issues(v)
        return issues

    def start_issues(self, v: tuple[float, ...]) -> list[DesignIssue]:
        """The torso must start inside the healthy height range, reset noise included."""
        z0 = self.start_height(v)
        low, high = self.healthy_z
        # The reset noise on the height only lifts, by up to RESET_NOISE.
        if low < z0 and z0 + RESET_NOISE < high:
            return []
        advice = ("lengthen the leg (raise p2 or p3 above p4) or the torso (p1)" if z0 <= low else
                  "shorten the leg (lower p2, p3 towards p4) or the torso (p1)")
        return [self._issue(
            1, v[1], "starts_healthy",
            f"resting on the floor the torso top would start at z = {z0:.3f} m (up to {z0 + RESET_NOISE:.3f} "
            f"with reset noise), outside the {self.task}'s healthy range ({low:g}, {high:g}) m, so every episode "
            f"would end at once; {advice}")]

    def build(self, v: tuple[float, ...], physics: PhysicsSettings) -> etree._Element:
        root = etree.Element("mujoco", model="hopper")
        sub(root, "compiler", angle="radian", autolimits="true")
        default = sub(root, "default", **{"class": "main"})
        sub(default, "joint", limited="true", armature="1", damping="1")
        # The reference's geom default: every geom collides (also with the others), frictionless among
        # themselves (condim 1; the floor's condim 3 wins against it).
        collide = "1" if physics.all_collide else "0"
        sub(default, "geom", contype=collide, conaffinity=collide, condim="1" if physics.all_collide else "3",
            solimp="0.8 0.8 0.01", solref="0.02 1", margin="0.001", material="geom", rgba="0.4 0.33 0.26 1.0")
        sub(default, "motor", ctrlrange="-.4 .4")
        physics.add_option(root)
        add_brax_custom(root, {"constraint_limit_stiffness": "10000", "constraint_stiffness": "10000",
                               "constraint_ang_damping": "20", "constraint_vel_damping": "20", "vel_damping": "1",
                               "ang_damping": "-0.05", "spring_mass_scale": "1", "spring_inertia_scale": "1",
                               "solver_maxls": "15"})
        visual = sub(root, "visual")
        sub(visual, "map", znear="0.02")
        visual_assets(root)
        world = sub(root, "worldbody")
        floor_and_light(world, size="20 20 0.125")
        foot = {} if physics.all_collide else {"contype": "1"}
        torso = add_torso(world, v, friction="0.9 0.005 0.0001")
        add_leg(torso, v, "", friction="0.9 0.005 0.0001", foot_friction="2 0.005 0.0001", foot_attrs=foot)
        actuator = sub(root, "actuator")
        for joint in ("thigh_joint", "leg_joint", "foot_joint"):
            sub(actuator, "motor", ctrlrange="-1.0 1.0", gear="200.0", joint=joint)
        return root


def add_brax_custom(root: etree._Element, numerics: dict[str, str]) -> None:
    """Brax's custom <numeric> parameters of the stock XML (read by Brax's non-MJX pipelines)."""
    custom = sub(root, "custom")
    for name, data in numerics.items():
        sub(custom, "numeric", data=data, name=name)


def add_torso(world: etree._Element, v: tuple[float, ...], friction: str, **geom_attrs: object) -> etree._Element:
    """The torso body at the torso top, with the planar root joints there (as the reference's template)."""
    zc = HopperDesignSpace.torso_pivot(v)
    torso = sub(world, "body", name="torso", pos=(0.0, 0.0, zc))
    sub(torso, "joint", name="rootx", pos="0 0 0", axis="1 0 0", limited="false", type="slide", armature="0",
        damping="0")
    sub(torso, "joint", name="rootz", pos="0 0 0", axis="0 0 1", limited="false", type="slide", armature="0",
        damping="0")
    sub(torso, "joint", name="rooty", pos="0 0 0", axis="0 1 0", limited="false", armature="0", damping="0")
    # fromto runs top to bottom: MuJoCo points the capsule's z axis from `to` to `from`, i.e. up, as stock.
    sub(torso, "geom", name="torso_geom", fromto=(0.0, 0.0, v[0] - zc, 0.0, 0.0, v[1] - zc), size=(v[6],),
        type="capsule", friction=friction, **geom_attrs)
    tracking_camera(torso, pos="0 -3 -0.25", quat="0.707107 0.707107 0 0")
    return torso


def add_leg(torso: etree._Element, v: tuple[float, ...], suffix: str, friction: str, foot_friction: str,
            geom_attrs: dict | None = None, foot_attrs: dict | None = None) -> None:
    """Thigh, leg and foot bodies below the hip; `suffix` ("" or "_left") names the walker's legs.
    `geom_attrs` go on the thigh and leg geoms, `foot_attrs` on the foot geom (contact flags)."""
    _, hip, knee, ankle, toe, heel, _, r_thigh, r_leg, r_foot = v
    geom_attrs, foot_attrs = geom_attrs or {}, foot_attrs or {}
    zc = HopperDesignSpace.torso_pivot(v)
    thigh = sub(torso, "body", name=f"thigh{suffix}", pos=(0.0, 0.0, hip - zc))
    sub(thigh, "joint", name=f"thigh{suffix}_joint", pos="0 0 0", axis="0 -1 0", range=HIP_RANGE)
    sub(thigh, "geom", name=f"thigh{suffix}_geom", fromto=(0.0, 0.0, 0.0, 0.0, 0.0, knee - hip), size=(r_thigh,),
        type="capsule", friction=friction, **geom_attrs)
    # The stock leg body's origin is the leg capsule's centre, with the knee joint above it.
    centre = 0.5 * (knee + ankle)
    leg = sub(thigh, "body", name=f"leg{suffix}", pos=(0.0, 0.0, centre - hip))
    sub(leg, "joint", name=f"leg{suffix}_joint", pos=(0.0, 0.0, knee - centre), axis="0 -1 0", range=KNEE_RANGE)
    sub(leg, "geom", name=f"leg{suffix}_geom", fromto=(0.0, 0.0, knee - centre, 0.0, 0.0, ankle - centre),
        size=(r_leg,), type="capsule", friction=friction, **geom_attrs)
    foot = sub(leg, "body", name=f"foot{suffix}", pos=(0.0, 0.0, ankle - centre))
    sub(foot, "joint", name=f"foot{suffix}_joint", pos="0 0 0", axis="0 -1 0", range=ANKLE_RANGE)
    # Heel to toe, so that the capsule's z axis points backwards (-x), exactly as the stock quat does.
    sub(foot, "geom", name=f"foot{suffix}_geom", fromto=(heel, 0.0, 0.0, toe, 0.0, 0.0), size=(r_foot,),
        type="capsule", friction=foot_friction, **foot_attrs)


class PlanarLegTask(Task):
    """What the hopper and the walker share: planar root (rootx, rootz, rooty), stock obs and terminations."""

    reset_noise_pos = RESET_NOISE
    reset_noise_vel = RESET_NOISE
    reset_vel_gaussian = False
    root_z_qpos = 1
    healthy_z: tuple[float, float] = HEALTHY_Z
    # Whether the stock env also terminates on any |q[2:]|, |qd| >= STATE_LIMIT (hopper yes, walker no).
    state_limit: float | None = None

    def observation(self, state) -> jax.Array:
        # Stock Brax: q with rootz replaced by the torso's world height, rootx dropped, velocities clipped.
        position = state.q.at[1].set(state.x.pos[0, 2])[1:]
        velocity = jp.clip(state.qd, -OBS_VELOCITY_CLIP, OBS_VELOCITY_CLIP)
        return jp.concatenate([position, velocity])

    def common_metrics(self, prev, state, action: jax.Array, dt: float) -> dict[str, jax.Array]:
        velocity = (state.x.pos[0] - prev.x.pos[0]) / dt
        return {
            "forward_reward": velocity[0],
            "healthy_reward": jp.array(1.0),
            "ctrl_cost": CTRL_COST_WEIGHT * jp.sum(jp.square(action)),
            "x_velocity": velocity[0],
            "z_velocity": velocity[2],
            "torso_height": state.x.pos[0, 2],
            "pitch": state.q[2],
            "pitch_rate": state.qd[2],
            "up_z": jp.cos(state.q[2]),
            # Exact and current: rooty is the torso's only rotation (Brax's xd trails q by one substep).
            "angular_velocity": jp.zeros(3).at[1].set(state.qd[2]),
            "joint_angles": state.q[3:],
            "joint_velocities": state.qd[3:],
            "foot_contact": self.foot_contact(state),
        }

    def metrics(self, prev, state, action: jax.Array, dt: float) -> dict[str, jax.Array]:
        return self.common_metrics(prev, state, action, dt)

    def uprightness(self, state) -> jax.Array:
        return jp.cos(state.q[2])

    def is_healthy(self, state) -> jax.Array:
        z, pitch = state.x.pos[0, 2], state.q[2]
        healthy = (z > self.healthy_z[0]) & (z < self.healthy_z[1]) & (jp.abs(pitch) < HEALTHY_PITCH)
        if self.state_limit is not None:
            state_vec = jp.concatenate([state.q[2:], state.qd])
            healthy &= jp.all(jp.abs(state_vec) < self.state_limit)
        return healthy


def planar_metric_specs(joints: str, n_joints: int, feet: str, n_feet: int, height: tuple[float, float],
                        ) -> tuple[MetricSpec, ...]:
    return (
        MetricSpec("forward_reward", (), "stock forward term: torso x velocity (m/s)"),
        MetricSpec("healthy_reward", (), f"stock survival bonus: 1.0 per step (the episode ends when the torso "
                                         f"top leaves z in ({height[0]:g}, {height[1]:g}) m or |pitch| >= 1)"),
        MetricSpec("ctrl_cost", (), "stock control cost 0.001 * sum(action**2)"),
        MetricSpec("x_velocity", (), "torso velocity along x, forward (m/s)"),
        MetricSpec("z_velocity", (), "torso vertical velocity (m/s)"),
        MetricSpec("torso_height", (), "torso top height above the floor (m): the torso frame's origin"),
        MetricSpec("pitch", (), "torso angle (rooty, rad): 0 upright, positive leans the torso forward (+x)"),
        MetricSpec("pitch_rate", (), "torso angular velocity about y (rad/s), the time derivative of pitch"),
        MetricSpec("up_z", (), "z-component of the torso's up axis, cos(pitch): 1 upright, 0 lying flat"),
        MetricSpec("angular_velocity", (3,), "torso angular velocity (wx, wy, wz) in the world frame (rad/s): "
                                             "(0, pitch_rate, 0), the body is planar"),
        MetricSpec("joint_angles", (n_joints,), f"hinge angles (rad), actuator order {joints}"),
        MetricSpec("joint_velocities", (n_joints,), "hinge angular velocities (rad/s), same order"),
        MetricSpec("foot_contact", (n_feet,), f"1.0 where a foot touches the floor: {feet}"),
    )


def planar_obs_fields(joints: str, n_joints: int) -> tuple[ObsField, ...]:
    j = n_joints
    clip = f"clipped to [-{OBS_VELOCITY_CLIP:g}, {OBS_VELOCITY_CLIP:g}]"
    return (
        ObsField(0, 1, "torso_z", "torso top height above the floor (m): the torso frame's origin"),
        ObsField(1, 2, "pitch", "torso angle (rooty, rad): 0 upright, positive leans forward (+x)"),
        ObsField(2, 2 + j, "joint_angles", f"hinge angles (rad): {joints}"),
        ObsField(2 + j, 3 + j, "x_velocity", f"torso x velocity (m/s), {clip}"),
        ObsField(3 + j, 4 + j, "z_velocity", f"torso vertical velocity (m/s), {clip}"),
        ObsField(4 + j, 5 + j, "pitch_rate", f"torso angular velocity about y (rad/s), {clip}"),
        ObsField(5 + j, 5 + 2 * j, "joint_velocities", f"hinge angular velocities (rad/s), same order, {clip}"),
    )


HOPPER_JOINTS = "thigh_joint (hip), leg_joint (knee), foot_joint (ankle)"


class HopperTask(PlanarLegTask):
    name = "hopper"
    title = "Hopper"
    paper_training = MappingProxyType(dict(algorithm="sac", num_timesteps=400_000, episode_length=800, action_repeat=1, discounting=0.997,
                          reward_scaling=30.0, learning_rate=6e-4, num_envs=12, batch_size=48,
                          normalize_observations=True, min_replay_size=2048, max_replay_size=50_000,
                          grad_updates_per_step=3, max_devices_per_host=1))
    description = ("make the one-legged hopper hop forward, in the positive x direction, as fast and as far as "
                   "possible without falling over")
    design_space = HopperDesignSpace()
    physics_profiles = HOPPER_PHYSICS
    episode_length = 800
    obs_fields = planar_obs_fields(HOPPER_JOINTS, 3)
    metric_specs = planar_metric_specs(HOPPER_JOINTS, 3, "the foot", 1, HEALTHY_Z)
    healthy_z = HEALTHY_Z
    state_limit = STATE_LIMIT
    foot_geoms = ("foot_geom",)
    stock_xml = "hopper.xml"
    published_best = (1.02, 0.64, 0.26, 0.025, 0.26, -0.22, 0.065, 0.05, 0.04, 0.035)


HOPPER = HopperTask()
