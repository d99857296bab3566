"""Hopper and walker2d: design space (stock equivalence, rules, floor placement), observation, metrics, reward.

Both are Brax's planar legged robots on one 10-parameter design space (the walker has two copies of the
hopper's leg), so each check is written once and the per-task facts are a LeggedCase.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from types import SimpleNamespace
from typing import NamedTuple

import jax.numpy as jp
import mujoco
import numpy as np
import pytest
from model_helpers import (
    assert_stock_parts,
    capsule_ends,
    compiled_design,
    lowest_robot_point,
    posed,
    stock_model_of,
)
from model_helpers import with_values as with_default
from task_cases import assert_documented_metrics, each_case, each_task, rollout_with_step_keys

from shared.design_space import FLOOR_CLEARANCE, DesignSpace, InvalidDesign
from shared.rewards.compile import compile_reward, split_reward
from shared.rewards.programs import shipped_source
from shared.tasks import get_task
from shared.tasks.base import Task
from shared.tasks.hopper import HOPPER, HOPPER_JOINTS
from shared.tasks.walker2d import WALKER2D, WALKER_JOINTS


class Message(NamedTuple):
    """A design breaking one rule, and what its issue's message (and value) must say."""

    changes: dict[str, object]
    fragments: tuple[str, ...]
    value: float | None = None


@dataclass(frozen=True)
class LeggedCase:
    """What a planar legged task's checks need to know about it."""

    task: Task
    stock_xml: str
    n_joints: int
    healthy_z: tuple[float, float]  # the torso height range outside which an episode ends
    legs: dict[str, str | None]  # name suffix of each leg's bodies -> its test id (None: the only leg)
    moved_body_frames: tuple[str, ...]  # bodies whose frame differs from the stock's (the floor rule's lift)
    invalid: dict[str, tuple[object, list[tuple[str, str]]]]  # case -> (params, expected (param, rule) issues)
    messages: tuple[Message, ...]  # beyond MONOTONE_MESSAGE, which both give
    obs_size: int
    obs_stops: tuple[int, ...]  # where each of OBS_FIELD_NAMES ends (the first starts at 0)
    joints_text: str
    terminations: dict[str, tuple[dict[str, float], bool]]  # case -> (fake_state arguments, healthy)
    state_limit: float | None  # the stock env's |q[2:]|, |qd| termination guard, where it has one
    episode_length: int
    falls_in_env_0: bool  # whether the random rollout's env 0 has fallen (done) by its last step
    appendix_d_reward: str

    @property
    def space(self) -> DesignSpace:
        return self.task.design_space

    @property
    def default(self) -> list[object]:
        return list(self.space.default)

    def with_values(self, **changes: object) -> list[object]:
        return with_default(self.space.default, **changes)


def invalid_cases(v) -> dict[str, tuple[object, list[tuple[str, str]]]]:
    """The cases the hopper and the walker reject alike; `v(**changes)` is the task's default with changes."""
    return {
        "count": (v()[:9], [("parameters", "count")]),
        "type": ("1.45 1.05", [("parameters", "type")]),
        "non-number": (v(p3="0.6"), [("p3", "number")]),
        "none": (v(p8=None), [("p8", "number")]),
        "bool": (v(p7=True), [("p7", "number")]),
        "nan": (v(p1=float("nan")), [("p1", "finite")]),
        "inf": (v(p5=float("inf")), [("p5", "finite")]),
        "above bounds": (v(p1=3.5), [("p1", "bounds")]),
        "below bounds": (v(p6=-0.9), [("p6", "bounds")]),
        "radius too large": (v(p10=0.25), [("p10", "bounds")]),
        # Radii are bounded below by 0.01, so a non-positive radius breaks its bounds.
        "zero radius": (v(p8=0.0), [("p8", "bounds")]),
        "negative radius": (v(p9=-0.04), [("p9", "bounds")]),
        "hip above torso top": (v(p2=1.5), [("p2", "monotone_z")]),
        "knee level with hip": (v(p3=1.05), [("p3", "monotone_z")]),
        "ankle above knee": (v(p4=0.7), [("p4", "monotone_z")]),
        "two orderings broken": (v(p2=1.5, p4=0.7), [("p2", "monotone_z"), ("p4", "monotone_z")]),
        "zero-length foot": (v(p5=0.1, p6=0.1), [("p5", "foot_span")]),
        "torso radius >= torso": (v(p1=1.09), [("p7", "radius_lt_length")]),
        "thigh radius >= thigh": (v(p3=1.01), [("p8", "radius_lt_length")]),
        # Torso top 3 m, 3.05 m above the foot's lowest point (-0.05): it would start at z = 3.052 > 2.
        "starts too high": (v(p1=3.0, p2=2.5, p3=1.0, p4=0.01), [("p2", "starts_healthy")]),
        # z0 = 2.035 - 0.04 + 0.002 = 1.997 is healthy, but the reset noise on the height may lift it to 2.002.
        "reset noise lifts it out": (v(p1=2.035), [("p2", "starts_healthy")]),
    }


def terminations(low: tuple[float, float, float]) -> dict[str, tuple[dict[str, float], bool]]:
    """The termination cases both share; `low` is (just healthy, the bound, below it) for the torso height."""
    just_in, bound, below = low
    return {
        "upright": ({}, True),
        f"z {just_in:g}": ({"z": just_in}, True), f"z {bound:g}": ({"z": bound}, False),
        f"z {below:g}": ({"z": below}, False),
        "z 1.99": ({"z": 1.99}, True), "z 2": ({"z": 2.0}, False),
        "pitch 0.99": ({"pitch": 0.99}, True), "pitch -1": ({"pitch": -1.0}, False),
        "pitch 1.3": ({"pitch": 1.3}, False),
    }


_hop = partial(with_default, HOPPER.design_space.default)
_walk = partial(with_default, WALKER2D.design_space.default)
TOO_HIGH = {"p1": 3.0, "p2": 2.5, "p3": 1.0, "p4": 0.01}
MONOTONE_MESSAGE = Message({"p2": 1.5}, ("1.5", "1.45", "p1 > p2 > p3 > p4"))
OBS_FIELD_NAMES = ("torso_z", "pitch", "joint_angles", "x_velocity", "z_velocity", "pitch_rate", "joint_velocities")

HOPPER_CASE = LeggedCase(
    task=HOPPER, stock_xml="hopper.xml", n_joints=3, healthy_z=(0.7, 2.0), legs={"": None}, moved_body_frames=("torso", "thigh", "foot"),
    invalid={
        **invalid_cases(_hop),
        "foot span reversed": (_hop(p5=-0.13, p6=0.26), [("p5", "foot_span")]),
        "leg radius >= leg": (_hop(p4=0.57), [("p9", "radius_lt_length")]),
        "foot radius >= foot": (_hop(p5=0.04, p6=-0.01), [("p10", "radius_lt_length")]),
        # Torso top 0.7 m, 0.66 m above the foot's lowest point (0.04): it would start at z = 0.662 < 0.7.
        "starts too low": (_hop(p1=0.7, p2=0.55, p3=0.35), [("p2", "starts_healthy")]),
    },
    # The leg's radius 0.04 against its length 0.03.
    messages=(Message(TOO_HIGH, ("3.052", "(0.7, 2)")), Message({"p4": 0.57}, ("0.03",), value=0.04)),
    obs_size=11, obs_stops=(1, 2, 5, 6, 7, 8, 11),  # Brax's hopper: 5 positions (no rootx) + 6 velocities
    joints_text=HOPPER_JOINTS,
    terminations={**terminations((0.71, 0.7, 0.5)),
                  "qd 99": ({"qd": 99.0}, True), "qd -100": ({"qd": -100.0}, False),
                  "joint 100": ({"joint": 100.0}, False)},
    state_limit=100.0, episode_length=800,
    falls_in_env_0=False,  # the stock hopper does not fall in 0.1 s
    # Appendix D's D2C hopper reward, written against the documented metrics only (KeyError otherwise).
    appendix_d_reward='''
def compute_reward(obs, action, prev_action, dt, metrics):
    vx = metrics["x_velocity"]
    upright = jp.clip((0.2 - jp.abs(metrics["pitch"])) / 0.2, 0.0, 1.0)
    h = jp.clip((metrics["torso_height"] - 0.7) / 0.3, 0.0, 1.0) * upright
    b = jp.tanh((metrics["z_velocity"] / 1.5) ** 2)
    t = jp.tanh((metrics["pitch_rate"] / 6.0) ** 2)
    j = jp.tanh(jp.mean((metrics["joint_velocities"] / 10.0) ** 2))
    c = jp.mean(action ** 2)
    s_m = jp.mean((action - prev_action) ** 2)
    back = jp.tanh(jp.maximum(-vx, 0.0) / 1.0)
    return (2.0 * jp.tanh(vx / 2.0) + jp.tanh((vx - 3.0) / 2.0) + h - 0.6 * b - 0.5 * t - 0.3 * j - 0.08 * c
            - 0.05 * s_m - back)
''',
)

WALKER_CASE = LeggedCase(
    task=WALKER2D, stock_xml="walker2d.xml", n_joints=6, healthy_z=(0.8, 2.0),
    legs={"": "right", "_left": "left"},
    moved_body_frames=("torso", "thigh", "foot", "thigh_left", "foot_left"),
    invalid={
        **invalid_cases(_walk),
        "foot span reversed": (_walk(p5=0.0, p6=0.2), [("p5", "foot_span")]),
        "leg radius >= leg": (_walk(p3=0.13), [("p9", "radius_lt_length")]),
        "foot radius >= foot": (_walk(p5=0.05), [("p10", "radius_lt_length")]),
        # Torso top 0.8 m, 0.76 m above the feet's lowest point: it would start at z = 0.762 < 0.8 (healthy for
        # the hopper).
        "starts too low": (_walk(p1=0.8, p2=0.65, p3=0.4), [("p2", "starts_healthy")]),
    },
    messages=(Message(TOO_HIGH, ("3.052", "(0.8, 2)", "walker2d")),
              Message({"p3": 0.13}, ("0.03",), value=0.04)),  # the leg's radius 0.04 against its length 0.03
    obs_size=17, obs_stops=(1, 2, 8, 9, 10, 11, 17),  # Brax's walker2d: 8 positions (no rootx) + 9 velocities
    joints_text=WALKER_JOINTS,
    # Brax's walker, unlike its hopper, has no state-range guard.
    terminations={**terminations((0.81, 0.8, 0.75)),
                  "qd -150": ({"qd": -150.0}, True), "joint 150": ({"joint": 150.0}, True)},
    state_limit=None, episode_length=1000,
    falls_in_env_0=True,  # full random torques tip the light walker past |pitch| = 1 within 0.1 s (seen: step 10)
    # Appendix D's D2C walker reward, written against the documented metrics only (KeyError otherwise).
    appendix_d_reward='''
def compute_reward(obs, action, prev_action, dt, metrics):
    u = jp.exp(-(metrics["pitch"] / 0.6) ** 2)
    h = jp.exp(-((metrics["torso_height"] - 1.15) / 0.35) ** 2)
    progress = metrics["x_velocity"] * jp.tanh(0.6 * u + 0.4 * h)
    c = jp.mean(action ** 2)
    s_m = jp.mean((action - prev_action) ** 2) / dt
    p_r = (metrics["pitch_rate"] / 3.0) ** 2
    b = (metrics["z_velocity"] / 1.5) ** 2
    f = jp.mean(metrics["foot_joint_velocities"] ** 2)
    return progress + 0.15 * u * h - 0.004 * c - 0.0025 * s_m - 0.02 * p_r - 0.02 * b - 0.0015 * f
''',
)

CASES = (HOPPER_CASE, WALKER_CASE)
TASKS = each_task(CASES)
LEGS = each_case(CASES, lambda c: [(label, suffix) for suffix, label in c.legs.items()])


# ---- the default design is the stock Brax robot ---------------------------------------------------
@pytest.mark.parametrize("case", TASKS)
def test_registry_returns_the_task(case):
    assert get_task(case.task.name) is case.task
    assert case.task.stock_xml == case.stock_xml and case.space.size == 10
    assert case.task.action_size == case.n_joints and case.task.healthy_z == case.healthy_z


@pytest.mark.parametrize("case", TASKS)
def test_default_reproduces_stock_masses_sizes_and_structure(case):
    # The fast profile keeps stock Brax's solver iterations and contact set; the reference profile's
    # settings are pinned by test_reference_physics.py.
    stock, model = stock_model_of(case.task), compiled_design(case.task, case.default, "fast")
    expected_friction = stock.geom_friction.copy()
    if case.task.name == "walker2d":  # the reference's right foot: 1.9, like the left (stock: 0.9)
        expected_friction[stock.geom("foot_geom").id, 0] = 1.9
    assert_stock_parts(model, stock)
    # The stock's actuators are unnamed: they match by the joint each drives.
    assert [model.actuator(i).trnid[0] for i in range(model.nu)] == [stock.actuator(i).trnid[0]
                                                                     for i in range(stock.nu)]
    for field in ("body_inertia", "body_iquat", "geom_quat", "geom_friction", "geom_margin", "geom_solimp",
                  "geom_contype", "geom_conaffinity", "geom_condim", "geom_type", "jnt_type", "jnt_axis",
                  "jnt_range", "jnt_limited", "dof_damping", "dof_armature", "actuator_gear",
                  "actuator_ctrlrange", "body_parentid", "numeric_data"):
        want = expected_friction if field == "geom_friction" else getattr(stock, field)
        np.testing.assert_allclose(getattr(model, field), want, atol=1e-6, err_msg=field)
    assert (model.opt.timestep, model.opt.iterations, model.opt.solver) == (0.002, 4, stock.opt.solver)
    assert model.opt.ls_iterations == stock.opt.ls_iterations


@pytest.mark.parametrize("case", TASKS)
def test_default_geometry_equals_stock_in_the_world_frame(case):
    """Body frames differ only at the torso (its frame at the top, as the reference's), the thighs (whose
    offsets from the torso frame follow) and the feet (see the task module's Deviation); everything
    physical matches."""
    stock, model = stock_model_of(case.task), compiled_design(case.task, case.default)
    s, m = posed(stock, keyframe=False), posed(model)
    torso_geom = stock.geom("torso_geom").id
    s_torso, m_torso = s.geom_xpos[torso_geom], m.geom_xpos[torso_geom]  # the torso capsule's centre
    np.testing.assert_allclose(m.geom_xpos[1:] - m_torso, s.geom_xpos[1:] - s_torso, atol=1e-9)
    np.testing.assert_allclose(m.geom_xmat[1:], s.geom_xmat[1:], atol=1e-9)
    # The root joints (rootx, rootz, rooty) sit at the torso top, half the torso (0.2 m) above the stock's.
    moved_roots = np.zeros_like(s.xanchor)
    moved_roots[:3, 2] = (case.default[0] - case.default[1]) / 2
    np.testing.assert_allclose(m.xanchor - m_torso, s.xanchor - s_torso + moved_roots, atol=1e-9)
    np.testing.assert_allclose(m.xipos[1:] - m_torso, s.xipos[1:] - s_torso, atol=1e-9)
    differing = [stock.body(b).name for b in range(1, stock.nbody)
                 if not np.allclose(model.body_pos[b], stock.body_pos[b], atol=1e-9)]
    assert differing == list(case.moved_body_frames)
    # The floor rule: the stock torso starts at 1.25 with the foot 0.04 above the floor, ours 0.002 above;
    # the torso frame sits at the top, 0.2 m above the capsule's centre.
    assert m_torso[2] == pytest.approx(1.25 - 0.04 + FLOOR_CLEARANCE, abs=1e-12)
    assert m.xpos[1, 2] == pytest.approx(1.45 - 0.04 + FLOOR_CLEARANCE, abs=1e-12)


@pytest.mark.parametrize(("case", "leg"), LEGS)
def test_default_vector_is_read_off_the_stock_model(case, leg):
    """The stock walker's feet run from the ankle (x = 0) to x = 0.2, radius 0.06: p5 = 0.2, p6 = 0."""
    stock = stock_model_of(case.task)
    data = posed(stock, keyframe=False)
    torso_top, torso_bottom = capsule_ends(stock, data, "torso_geom")
    heel, toe = capsule_ends(stock, data, f"foot{leg}_geom")  # the stock foot's z axis points backwards
    anchors = {stock.joint(j).name: data.xanchor[j] for j in range(stock.njnt)}
    ankle = anchors[f"foot{leg}_joint"]
    derived = [torso_top[2], anchors[f"thigh{leg}_joint"][2], anchors[f"leg{leg}_joint"][2], ankle[2],
               toe[0] - ankle[0], heel[0] - ankle[0],
               *(stock.geom_size[stock.geom(g).id][0] for g in ("torso_geom", f"thigh{leg}_geom", f"leg{leg}_geom",
                                                               f"foot{leg}_geom"))]
    np.testing.assert_allclose(derived, case.default, atol=1e-9)
    assert torso_bottom[2] == pytest.approx(anchors[f"thigh{leg}_joint"][2])
    assert toe[2] == pytest.approx(ankle[2]) and heel[2] == pytest.approx(ankle[2])


# ---- published best and floor placement -----------------------------------------------------------
@pytest.mark.parametrize(("case", "design"), each_case(CASES, lambda c: [("default", "default"),
                                                                         ("published_best", "published_best")]))
def test_design_validates_compiles_and_starts_just_above_the_floor(case, design):
    params = case.default if design == "default" else list(case.task.published_best)
    assert case.space.validate(params) == []
    model = compiled_design(case.task, params)
    data = posed(model)
    assert np.all(model.key_qpos[0] == 0.0)  # the stock pose: every joint at zero
    assert lowest_robot_point(model, data) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
    torso_z = data.xpos[model.body("torso").id][2]
    assert torso_z == pytest.approx(case.space.start_height(tuple(params)), abs=1e-9)
    assert case.task.healthy_z[0] < torso_z < case.task.healthy_z[1]


@pytest.mark.parametrize(("case", "leg"), LEGS)
def test_published_best_is_lifted_out_of_the_floor(case, leg):
    # Its leg and foot radii (hopper 0.04, 0.035; walker 0.03, 0.025) exceed its ankle height (0.025; 0.02):
    # unlifted, both would start in the floor. The lift puts each leg's rounded end, the lowest point,
    # FLOOR_CLEARANCE above it.
    best = case.task.published_best
    assert best[3] - best[8] < 0 and best[3] - best[9] < 0
    model = compiled_design(case.task, best)
    data = posed(model)
    heel, toe = capsule_ends(model, data, f"foot{leg}_geom")
    _, leg_bottom = capsule_ends(model, data, f"leg{leg}_geom")
    assert leg_bottom[2] - best[8] == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
    assert heel[2] == pytest.approx(leg_bottom[2]) and heel[2] - best[9] > FLOOR_CLEARANCE
    assert toe[0] - heel[0] == pytest.approx(best[4] - best[5])


# ---- validation: every broken rule is named, and nothing invalid reaches MuJoCo --------------------
@pytest.mark.parametrize(("case", "invalid"), each_case(CASES, lambda c: c.invalid.items()))
def test_invalid_designs_are_rejected_naming_parameter_and_rule(case, invalid, monkeypatch):
    params, expected = invalid
    issues = case.space.validate(params)
    assert [(i.param, i.rule) for i in issues] == expected
    for issue in issues:
        assert issue.param in issue.message or issue.param == "parameters"

    def boom(*args, **kwargs):
        raise AssertionError("MuJoCo was called for an invalid design")

    monkeypatch.setattr(mujoco.MjModel, "from_xml_string", boom)
    with pytest.raises(InvalidDesign) as err:
        case.space.to_xml(params)
    assert [(i.param, i.rule) for i in err.value.issues] == expected


@pytest.mark.parametrize("case", TASKS)
def test_just_inside_the_healthy_start_is_accepted(case):
    # z0 = 2.03 - 0.04 + 0.002 = 1.992 (the torso top); with the reset noise at most 1.997 < 2.
    params = case.with_values(p1=2.03)
    assert case.space.validate(params) == []
    assert case.space.start_height(tuple(params)) == pytest.approx(1.992)


@pytest.mark.parametrize("case", TASKS)
def test_messages_name_the_value_and_the_rule(case):
    for message in (MONOTONE_MESSAGE, *case.messages):
        (issue,) = case.space.validate(case.with_values(**message.changes))
        for fragment in message.fragments:
            assert fragment in issue.message, (fragment, issue.message)
        if message.value is not None:
            assert issue.value == message.value


@pytest.mark.parametrize("case", TASKS)
def test_positivity_guard_behind_the_bounds(case):
    # Unreachable through validate() while radii are bounded below by 0.01; the rule itself must hold.
    v = tuple(case.with_values(p9=0.0))
    assert [(i.param, i.rule) for i in case.space.geometric_issues(v)] == [("p9", "positive")]


@pytest.mark.parametrize("case", TASKS)
def test_analytic_start_height_matches_mujoco_across_designs(case):
    rng = np.random.default_rng(0)
    checked = 0
    while checked < 12:
        z = np.sort(rng.uniform(0.2, 2.0, 4))[::-1]
        toe, heel = rng.uniform(0.0, 0.5), rng.uniform(-0.6, 0.0)
        params = [*z, toe, heel, *rng.uniform(0.01, 0.2, 4)]
        if case.space.validate(params):
            continue
        model = compiled_design(case.task, params)
        data = posed(model)
        assert data.xpos[1][2] == pytest.approx(case.space.start_height(tuple(params)), abs=1e-9)
        assert lowest_robot_point(model, data) == pytest.approx(FLOOR_CLEARANCE, abs=1e-9)
        checked += 1


# ---- observation, terminations, metrics and the stock reward --------------------------------------
@pytest.mark.parametrize("case", TASKS)
def test_observation_layout_tiles_the_stock_observation(case):
    fields = case.task.obs_fields
    assert fields[0].start == 0 and all(a.stop == b.start for a, b in zip(fields, fields[1:], strict=False))
    assert case.task.obs_size == case.obs_size
    starts = (0, *case.obs_stops[:-1])
    assert [(f.name, f.start, f.stop) for f in fields] == list(zip(OBS_FIELD_NAMES, starts, case.obs_stops, strict=True))
    assert case.joints_text in case.task.observation_layout_text()


def fake_state(n_joints: int, z: float = 1.2, pitch: float = 0.0, qd: float = 0.0, joint: float = 0.0):
    """The fields is_healthy reads: rootx, rootz, rooty and the hinges; the torso first of the bodies."""
    q = jp.zeros(3 + n_joints).at[1].set(z - 1.2).at[2].set(pitch).at[3].set(joint)
    pos = jp.zeros((n_joints + 1, 3)).at[0, 2].set(z)
    return SimpleNamespace(q=q, qd=jp.full(3 + n_joints, qd), x=SimpleNamespace(pos=pos))


@pytest.mark.parametrize(("case", "termination"), each_case(CASES, lambda c: c.terminations.items()))
def test_stock_terminations_as_published(case, termination):
    state, healthy = termination
    assert case.task.state_limit == case.state_limit
    assert bool(case.task.is_healthy(fake_state(case.n_joints, **state))) is healthy


@pytest.mark.parametrize("case", TASKS)
def test_reset_noise_and_physics_are_stock(case):
    task = case.task
    assert (task.reset_noise_pos, task.reset_noise_vel, task.reset_vel_gaussian) == (5e-3, 5e-3, False)
    assert task.root_z_qpos == 1 and task.default_model.joint(task.root_z_qpos).name == "rootz"
    assert (task.physics.n_frames, task.physics.timestep) == (4, 0.002)
    assert task.physics.dt == pytest.approx(0.008)
    assert task.episode_length == case.episode_length


@pytest.mark.parametrize("case", TASKS)
def test_env_steps_with_every_metric_documented(case, stock_env):
    task, rollout = case.task, rollout_with_step_keys(stock_env, case.task.name)
    states = rollout.states
    assert states[0].obs.shape == (2, task.obs_size) and rollout.env.action_size == case.n_joints
    contact = np.zeros((2, len(task.foot_geoms)))
    for t in range(1, len(states)):
        if not case.falls_in_env_0:
            assert np.all(np.asarray(states[t].done) == 0.0)
        for i in range(2):
            _, cur, _ = rollout.transition(t, i)
            metrics = rollout.metrics(task, t, i)
            assert_documented_metrics(task, metrics)
            z, pitch = float(cur.x.pos[0, 2]), float(cur.q[2])
            healthy = case.healthy_z[0] < z < case.healthy_z[1] and abs(pitch) < 1.0
            if case.state_limit is not None:
                state_vec = np.concatenate([np.asarray(cur.q)[2:], np.asarray(cur.qd)])
                healthy = healthy and bool(np.all(np.abs(state_vec) < case.state_limit))
            assert float(states[t].done[i]) == (0.0 if healthy else 1.0)
            contact[i] = np.maximum(contact[i], np.asarray(metrics["foot_contact"]))
    # It starts 2 mm up and lands: every env on some foot, and each foot touches down in some env.
    assert np.all(contact.max(axis=1) == 1.0) and np.all(contact.max(axis=0) == 1.0)
    if case.falls_in_env_0:
        assert float(states[-1].done[0]) == 1.0


@pytest.mark.parametrize("case", TASKS)
def test_metrics_and_observation_read_the_right_state(case, stock_env):
    task, rollout = case.task, rollout_with_step_keys(stock_env, case.task.name)
    n = case.n_joints
    prev, cur, _ = rollout.transition(len(rollout.states) - 1, 0)
    m = rollout.metrics(task, len(rollout.states) - 1, 0)
    obs = np.asarray(rollout.states[-1].obs[0])
    q, qd = np.asarray(cur.q), np.asarray(cur.qd)
    torso_z = float(cur.x.pos[0, 2])
    assert float(m["torso_height"]) == pytest.approx(torso_z) and obs[0] == pytest.approx(torso_z)
    # Brax's x (MuJoCo's xpos) is computed before the last substep's integration of q, as in the stock
    # env, so it trails the rootz coordinate by at most one substep of motion.
    lag = float(abs(qd[1])) * task.physics.timestep * 1.5 + 1e-6
    assert torso_z == pytest.approx(float(task.default_model.body_pos[1][2]) + q[1], abs=lag)
    assert float(m["pitch"]) == pytest.approx(q[2]) and obs[1] == pytest.approx(q[2])
    assert float(m["pitch_rate"]) == pytest.approx(qd[2]) and float(m["up_z"]) == pytest.approx(math.cos(q[2]))
    np.testing.assert_allclose(m["joint_angles"], q[3:], atol=1e-7)
    np.testing.assert_allclose(obs[2:2 + n], q[3:], atol=1e-7)
    np.testing.assert_allclose(obs[2 + n:], np.clip(qd, -10.0, 10.0), atol=1e-7)
    np.testing.assert_allclose(m["joint_velocities"], qd[3:], atol=1e-7)
    np.testing.assert_allclose(m["angular_velocity"], [0.0, qd[2], 0.0], atol=1e-7)
    # Brax's xd (one substep behind, like x) agrees that the torso turns about y only.
    np.testing.assert_allclose(np.asarray(cur.xd.ang[0])[[0, 2]], 0.0, atol=1e-5)
    dz = (float(cur.x.pos[0, 2]) - float(prev.x.pos[0, 2])) / float(rollout.env.dt)
    assert float(m["z_velocity"]) == pytest.approx(dz, rel=1e-5, abs=1e-5)


@pytest.mark.parametrize("case", TASKS)
def test_stock_reward_equals_the_brax_formula(case, stock_env):
    task, rollout = case.task, rollout_with_step_keys(stock_env, case.task.name)
    env, states, actions = rollout.env, rollout.states, rollout.actions
    reward_fn = compile_reward(task.stock_reward_source())
    for t in (1, len(states) - 1):
        for i in range(2):
            prev, cur, action = rollout.transition(t, i)
            action = np.asarray(action)
            x_velocity = (float(cur.x.pos[0, 0]) - float(prev.x.pos[0, 0])) / float(env.dt)
            by_hand = x_velocity + 1.0 - 1e-3 * float(np.sum(action**2))
            assert float(states[t].reward[i]) == pytest.approx(by_hand, rel=1e-5, abs=1e-5)
            metrics = rollout.metrics(task, t, i)
            reward, components = reward_fn(states[t].obs[i], actions[t - 1][i], actions[t - 2][i] if t > 1
                                           else jp.zeros(case.n_joints), env.dt, metrics)
            assert float(reward) == pytest.approx(by_hand, rel=1e-5, abs=1e-5)
            assert float(components["ctrl"]) == pytest.approx(-1e-3 * float(np.sum(action**2)), rel=1e-5)
            assert float(states[t].metrics["reward/forward"][i]) == pytest.approx(x_velocity, rel=1e-5, abs=1e-5)


@pytest.mark.parametrize("case", TASKS)
def test_appendix_d_reward_is_expressible_from_the_metrics(case, stock_env):
    rollout = rollout_with_step_keys(stock_env, case.task.name)
    last = len(rollout.states) - 1
    metrics = rollout.metrics(case.task, last, 0)
    args = (rollout.states[-1].obs[0], rollout.actions[-1][0], rollout.actions[-2][0], rollout.env.dt, metrics)
    reward = float(compile_reward(case.appendix_d_reward)(*args))
    assert np.isfinite(reward)
    # The shipped transcription (shared/rewards/programs/<task>_paper.py) must agree with this one.
    shipped, _ = split_reward(compile_reward(shipped_source(case.task.name, "paper"))(*args))
    assert float(shipped) == pytest.approx(reward, rel=1e-5, abs=1e-6)
