"""HalfCheetah: a planar runner with a capsule torso, a head and two three-segment legs (24 parameters).

Parameterization (the published reference's "link endpoints", so its published designs keep their
meaning). All coordinates are (x, z) in metres in the sagittal plane, each relative to the frame of
the body that owns the capsule; every hinge turns about the y axis:

- p1, p2: the torso capsule runs along x from x = p1 (back) to x = p2 (front); the root joints
  (rootx, rootz slides and the rooty hinge) sit at x = 0, so p1 < 0 < p2. The back hip joint is at
  the torso's back end (p1, 0), the front hip joint at its front end (p2, 0).
- p3, p4: the head capsule runs from the torso's front end (p2, 0) to the tip (p3, p4).
- p5..p10: back leg. The thigh capsule runs from the back hip to (p5, p6); the knee (bshin joint)
  sits at that end; the shin runs from the knee to (p7, p8), relative to the knee; the ankle (bfoot
  joint) sits there; the foot runs from the ankle to (p9, p10), relative to the ankle.
- p11..p16: front leg, the same chain from the front hip: thigh end (p11, p12), shin end (p13, p14),
  foot end (p15, p16).
- p17..p24: capsule radii of torso, head, back thigh, back shin, back foot, front thigh, front shin,
  front foot.

As in the stock model the cheetah weighs 14 kg whatever its shape: the stock's
`settotalmass="14"` is written as one uniform geom density 14 kg / (total capsule volume), which
gives the same masses and inertias (MuJoCo 4 deprecates `settotalmass`). Joint ranges, stiffness,
damping, armature, gears, frictions and Brax's custom numerics are the stock ones. Physics: the
reference profile is the reference's template (explicit Euler at 0.01 s, MuJoCo's default solver,
every geom colliding with the floor); the fast profile keeps stock Brax's 4 solver iterations and
its contact set (only the head, thighs and feet collide).

Deviation. The stock model does not place its capsules on the joint chain: each leg capsule starts
5-19 mm away from its own joint and ends up to 29 mm away from the next one, and the head starts
15 mm ahead of the torso's front end. In this parameterization a capsule starts exactly at its
body's joint and the next joint sits exactly at its end. The stock-equivalent default therefore
keeps every stock capsule's direction and length (the segment from `pos - half_length*axis` to
`pos + half_length*axis`, translated to start at the joint), so body masses and geom sizes equal the
stock model's exactly, while the knee and ankle joints move by up to 27 mm relative to their parent
bodies and the head by 15 mm; body centres of mass move by up to 19 mm and the torso's inertia (the
head moved) by up to 2.6 %, the leg bodies' principal inertias are unchanged (test_half_cheetah
bounds these differences). The stock torso starts at z = 0.7 m, its feet 76 mm above the floor;
here the floor rule lowers every design until its lowest point is FLOOR_CLEARANCE above the floor.
The reference template also widened the front joints' ranges (fthigh -1.5..0.8, fshin -1.2..1.1,
ffoot -3.1..-0.3 rad); we keep the stock ranges (docs/deviations.md: the reference's ffoot range
excludes the initial pose, 0 rad).
"""

from __future__ import annotations

import math
from types import MappingProxyType

import jax
import jax.numpy as jp
from lxml import etree

from shared.design_space import DesignIssue, DesignSpace, Parameter, segment_length
from shared.mjcf import floor_and_light, sub, tracking_camera, visual_assets
from shared.tasks.base import MetricSpec, ObsField, PhysicsSettings, Task, profiles

TOTAL_MASS = 14.0  # kg, the stock model's settotalmass


def _stock_segment(angle: float, half_length: float, sign: float) -> tuple[float, float]:
    """(x, z) of a stock capsule's segment, from its end nearer the joint to its far end.

    The stock writes capsules as pos + axisangle="0 1 0 angle" + half-length; the capsule axis is
    R_y(angle) applied to z, i.e. (sin angle, 0, cos angle); `sign` picks which end is nearer the joint.
    """
    return (sign * 2 * half_length * math.sin(angle), sign * 2 * half_length * math.cos(angle))


# The stock capsules (brax/envs/assets/half_cheetah.xml): axisangle, half-length, orientation.
_STOCK_HEAD = _stock_segment(0.87, 0.15, +1)
_STOCK_LEG = (
    _stock_segment(-3.8, 0.145, +1),  # bthigh
    _stock_segment(-2.03, 0.15, +1),  # bshin
    _stock_segment(-0.27, 0.094, -1),  # bfoot
    _stock_segment(0.52, 0.133, -1),  # fthigh
    _stock_segment(-0.6, 0.106, -1),  # fshin
    _stock_segment(-0.6, 0.07, -1),  # ffoot
)
STOCK_RADIUS = 0.046
STOCK_TORSO_HALF = 0.5

# Leg bodies in stock order: name, stock hinge range (rad), stiffness, damping, collides with the floor.
LEG_BODIES = (
    ("bthigh", "-.52 1.05", "240", "6", True),
    ("bshin", "-.785 .785", "180", "4.5", False),
    ("bfoot", "-.4 .785", "120", "3", True),
    ("fthigh", "-1 .7", "180", "4.5", True),
    ("fshin", "-1.2 .87", "120", "3", False),
    ("ffoot", "-.5 .5", "60", "1.5", True),
)
SEGMENT_NAMES = ("back thigh", "back shin", "back foot", "front thigh", "front shin", "front foot")
GEARS = (("bthigh", "120"), ("bshin", "90"), ("bfoot", "60"), ("fthigh", "120"), ("fshin", "60"), ("ffoot", "30"))
# Brax's custom numerics of the stock model: only its spring/positional pipelines read them, not
# MJX; kept so that any Brax pipeline sees the stock settings.
BRAX_CUSTOM = (
    ("constraint_limit_stiffness", "10000"),
    ("constraint_stiffness", "20000"),
    ("constraint_ang_damping", "10 2 2 2 10 2 1"),
    ("constraint_vel_damping", "10"),
    ("ang_damping", "-0.01"),
    ("baumgarte_erp", "0.2"),
    ("spring_mass_scale", "0.3"),
    ("spring_inertia_scale", "0.8"),
    ("solver_maxls", "50"),
)


def capsule_volume(radius: float, length: float) -> float:
    """Volume of a capsule (cylinder of `length` plus two hemispheres), as MuJoCo computes it."""
    return math.pi * radius * radius * length + 4.0 / 3.0 * math.pi * radius**3


# The reference: 5 frames of 0.01 s, explicit Euler, MuJoCo's default solver (its env class overrides
# nothing on MJX), every geom colliding; fast: stock Brax's 4 iterations and contact set.
HALF_CHEETAH_PHYSICS = profiles(PhysicsSettings(n_frames=5, timestep=0.01, contacts="all"),
                                iterations=4, contacts="feet")


class HalfCheetahDesignSpace(DesignSpace):
    physics_profiles = HALF_CHEETAH_PHYSICS
    task = "half_cheetah"
    parameters = (
        Parameter("p1", "torso back end x (back hip joint position), relative to the root", "m", -2.0, 2.0),
        Parameter("p2", "torso front end x (front hip joint position), relative to the root", "m", -2.0, 2.0),
        Parameter("p3", "head tip x in the torso frame (the head runs from the torso's front end (p2, 0) to "
                        "(p3, p4))", "m", -2.0, 2.0),
        Parameter("p4", "head tip z in the torso frame (the head runs from the torso's front end (p2, 0) to "
                        "(p3, p4))", "m", -2.0, 2.0),
        Parameter("p5", "back thigh end x relative to the back hip (the back knee's position)", "m", -2.0, 2.0),
        Parameter("p6", "back thigh end z relative to the back hip (the back knee's position)", "m", -2.0, 2.0),
        Parameter("p7", "back shin end x relative to the back knee (the back ankle's position)", "m", -2.0, 2.0),
        Parameter("p8", "back shin end z relative to the back knee (the back ankle's position)", "m", -2.0, 2.0),
        Parameter("p9", "back foot end x relative to the back ankle", "m", -2.0, 2.0),
        Parameter("p10", "back foot end z relative to the back ankle", "m", -2.0, 2.0),
        Parameter("p11", "front thigh end x relative to the front hip (the front knee's position)", "m", -2.0, 2.0),
        Parameter("p12", "front thigh end z relative to the front hip (the front knee's position)", "m", -2.0, 2.0),
        Parameter("p13", "front shin end x relative to the front knee (the front ankle's position)", "m", -2.0, 2.0),
        Parameter("p14", "front shin end z relative to the front knee (the front ankle's position)", "m", -2.0, 2.0),
        Parameter("p15", "front foot end x relative to the front ankle", "m", -2.0, 2.0),
        Parameter("p16", "front foot end z relative to the front ankle", "m", -2.0, 2.0),
        Parameter("p17", "torso capsule radius", "m", 0.01, 0.2),
        Parameter("p18", "head capsule radius", "m", 0.01, 0.2),
        Parameter("p19", "back thigh capsule radius", "m", 0.01, 0.2),
        Parameter("p20", "back shin capsule radius", "m", 0.01, 0.2),
        Parameter("p21", "back foot capsule radius", "m", 0.01, 0.2),
        Parameter("p22", "front thigh capsule radius", "m", 0.01, 0.2),
        Parameter("p23", "front shin capsule radius", "m", 0.01, 0.2),
        Parameter("p24", "front foot capsule radius", "m", 0.01, 0.2),
    )
    # Stock-equivalent: stock torso, head and leg capsules with their stock directions and lengths.
    default = (
        -STOCK_TORSO_HALF, STOCK_TORSO_HALF,
        STOCK_TORSO_HALF + _STOCK_HEAD[0], _STOCK_HEAD[1],
        *(c for seg in _STOCK_LEG for c in seg),
        *(STOCK_RADIUS,) * 8,
    )

    @staticmethod
    def segments(v: tuple[float, ...]) -> list[tuple[str, int, float]]:
        """(name, radius index, length) of every capsule."""
        out = [("torso", 16, v[1] - v[0]), ("head", 17, segment_length(v[2] - v[1], v[3]))]
        for k, name in enumerate(SEGMENT_NAMES):
            out.append((name, 18 + k, segment_length(v[4 + 2 * k], v[5 + 2 * k])))
        return out

    def density(self, v: tuple[float, ...]) -> float:
        """The uniform density that makes the whole cheetah weigh TOTAL_MASS."""
        volume = sum(capsule_volume(v[r], length) for _, r, length in self.segments(v))
        return TOTAL_MASS / volume

    def geometric_issues(self, v: tuple[float, ...]) -> list[DesignIssue]:
        issues = self.positive(v, range(16, 24))
        if not v[0] < 0.0:
            issues.append(self._issue(0, v[0], "torso_spans_root",
                                      f"p1 (torso back end x) = {v[0]:g} must be < 0: the torso must reach "
                                      f"behind the root joint at x = 0"))
        if not v[1] > 0.0:
            issues.append(self._issue(1, v[1], "torso_spans_root",
                                      f"p2 (torso front end x) = {v[1]:g} must be > 0: the torso must reach "
                                      f"ahead of the root joint at x = 0"))
        if issues:
            return issues
        for name, r, length in self.segments(v):
            issues += self.radius_below_length(v, r, length, name)
        return issues

    def build(self, v: tuple[float, ...], physics: PhysicsSettings) -> etree._Element:
        root = etree.Element("mujoco", model="cheetah")
        sub(root, "compiler", angle="radian", coordinate="local", inertiafromgeom="true")
        default = sub(root, "default")
        sub(default, "joint", armature=".1", damping=".01", limited="true", solimplimit="0 .8 .03",
            solreflimit=".02 1", stiffness="8")
        sub(default, "geom", conaffinity="0", condim="3", contype="1" if physics.all_collide else "0",
            density=self.density(v),
            friction=".4 .1 .1", solimp="0.0 0.8 0.01", solref="0.02 1", rgba="0.4 0.33 0.26 1.0")
        sub(default, "motor", ctrllimited="true", ctrlrange="-1 1")
        sub(root, "size", nstack="300000", nuser_geom="1")
        physics.add_option(root)
        root.find("option").set("gravity", "0 0 -9.81")
        custom = sub(root, "custom")
        for name, data in BRAX_CUSTOM:
            sub(custom, "numeric", data=data, name=name)
        visual_assets(root)
        world = sub(root, "worldbody")
        floor_and_light(world)
        torso = sub(world, "body", name="torso", pos=(0.0, 0.0, 0.0))
        tracking_camera(torso)
        for name, axis in (("rootx", "1 0 0"), ("rootz", "0 0 1")):
            sub(torso, "joint", armature="0", axis=axis, damping="0", limited="false", name=name, pos="0 0 0",
                stiffness="0", type="slide")
        sub(torso, "joint", armature="0", axis="0 1 0", damping="0", limited="false", name="rooty", pos="0 0 0",
            stiffness="0", type="hinge")
        sub(torso, "geom", fromto=(v[0], 0.0, 0.0, v[1], 0.0, 0.0), name="torso", size=(v[16],), type="capsule")
        sub(torso, "geom", **({} if physics.all_collide else {"contype": "1"}),
            fromto=(v[1], 0.0, 0.0, v[2], 0.0, v[3]), name="head", size=(v[17],),
            type="capsule")
        for leg, hip_x in ((0, v[0]), (1, v[1])):
            parent, pos = torso, (hip_x, 0.0, 0.0)
            for k in range(3):
                i = 3 * leg + k
                name, joint_range, stiffness, damping, collides = LEG_BODIES[i]
                end = (v[4 + 2 * i], 0.0, v[5 + 2 * i])
                body = sub(parent, "body", name=name, pos=pos)
                sub(body, "joint", axis="0 1 0", damping=damping, name=name, pos="0 0 0", range=joint_range,
                    stiffness=stiffness, type="hinge")
                geom = {"contype": "1"} if collides and not physics.all_collide else {}
                sub(body, "geom", **geom, fromto=(0.0, 0.0, 0.0, *end), name=name, size=(v[18 + i],), type="capsule")
                parent, pos = body, end
        actuator = sub(root, "actuator")
        for joint, gear in GEARS:
            sub(actuator, "motor", gear=gear, joint=joint, name=joint)
        return root


class HalfCheetahTask(Task):
    name = "half_cheetah"
    title = "HalfCheetah"
    paper_training = MappingProxyType(dict(algorithm="ppo", num_timesteps=5_000_000, episode_length=400, action_repeat=1,
                          discounting=0.95, reward_scaling=3.0, learning_rate=3e-4, num_envs=128, batch_size=512,
                          unroll_length=15, num_minibatches=16, num_updates_per_batch=8, entropy_cost=0.001,
                          num_evals=8))
    hypervolume_objectives = ("distance", "efficiency")  # stability is uninformative (Sec. 5.3)
    description = ("make the planar half-cheetah run forward, in the positive x direction, as fast and as far "
                   "as possible")
    design_space = HalfCheetahDesignSpace()
    physics_profiles = HALF_CHEETAH_PHYSICS
    episode_length = 400
    obs_fields = (
        ObsField(0, 1, "rootz", "torso height relative to its starting height (rootz slide, m); "
                                "metrics['torso_height'] is the height above the floor"),
        ObsField(1, 2, "pitch", "torso pitch (rooty hinge angle, rad), positive nose-down"),
        ObsField(2, 8, "joint_angles", "hinge angles (rad): bthigh, bshin, bfoot (back leg), fthigh, fshin, "
                                       "ffoot (front leg)"),
        ObsField(8, 9, "x_velocity", "torso forward velocity (rootx slide, m/s)"),
        ObsField(9, 10, "z_velocity", "torso vertical velocity (rootz slide, m/s)"),
        ObsField(10, 11, "pitch_rate", "torso pitch rate (rooty hinge, rad/s)"),
        ObsField(11, 17, "joint_velocities", "hinge angular velocities (rad/s), same order as joint_angles"),
    )
    metric_specs = (
        MetricSpec("forward_reward", (), "stock forward term: torso x velocity (m/s)"),
        MetricSpec("ctrl_cost", (), "stock control cost 0.1 * sum(action**2)"),
        MetricSpec("x_velocity", (), "torso velocity along x, forward (m/s)"),
        MetricSpec("z_velocity", (), "torso vertical velocity (m/s)"),
        MetricSpec("torso_height", (), "torso centre (root joint) height above the floor (m)"),
        MetricSpec("pitch", (), "torso pitch (rad), 0 level, positive nose-down; |pitch| > pi/2 means upside "
                                "down"),
        MetricSpec("pitch_rate", (), "torso pitch angular velocity (rad/s)"),
        MetricSpec("up_z", (), "z-component of the torso's up axis, cos(pitch): 1 upright, -1 upside down"),
        MetricSpec("joint_angles", (6,), "hinge angles (rad): bthigh, bshin, bfoot, fthigh, fshin, ffoot"),
        MetricSpec("joint_velocities", (6,), "hinge angular velocities (rad/s), same order"),
        MetricSpec("foot_contact", (2,), "1.0 where a foot touches the floor: back foot, front foot"),
    )
    # Stock Brax half_cheetah: q += U(-0.1, 0.1), qd = 0.1 * N(0, 1).
    reset_noise_pos = 0.1
    reset_noise_vel = 0.1
    reset_vel_gaussian = True
    root_z_qpos = 1
    stock_xml = "half_cheetah.xml"
    published_best = (-0.55, 0.55, 0.95, 0.18, -0.16, -0.13, -0.18, -0.12, 0.22, -0.08, 0.22, -0.14, 0.18, -0.12,
                      -0.2, -0.08, 0.06, 0.04, 0.035, 0.03, 0.025, 0.03, 0.025, 0.02)
    foot_geoms = ("bfoot", "ffoot")

    def observation(self, state) -> jax.Array:
        # Stock Brax: every position but rootx, then every velocity.
        return jp.concatenate([state.q[1:], state.qd])

    def metrics(self, prev, state, action: jax.Array, dt: float) -> dict[str, jax.Array]:
        velocity = (state.x.pos[0] - prev.x.pos[0]) / dt
        return {
            "forward_reward": velocity[0],
            "ctrl_cost": 0.1 * jp.sum(jp.square(action)),
            "x_velocity": velocity[0],
            "z_velocity": velocity[2],
            "torso_height": state.x.pos[0, 2],
            "pitch": state.q[2],
            "pitch_rate": state.qd[2],
            "up_z": jp.cos(state.q[2]),
            "joint_angles": state.q[3:],
            "joint_velocities": state.qd[3:],
            "foot_contact": self.foot_contact(state),
        }

    def uprightness(self, state) -> jax.Array:
        return jp.cos(state.q[2])


HALF_CHEETAH = HalfCheetahTask()
