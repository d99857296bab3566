"""The physics stability screen (shared.stability): real MuJoCo rollouts under random actions."""

from __future__ import annotations

import time

import pytest

from services.orchestrator.engine.agents import DesignAnswer, design_validator
from services.orchestrator.engine.records import DesignProposal, ReliabilityStats
from services.trainer_worker.design_input import design_xml
from services.trainer_worker.errors import CandidateRejected
from shared.stability import PENETRATION_LIMIT, VELOCITY_LIMIT, screen, screen_xml, validate_design
from shared.tasks import TASK_NAMES, get_task

# In bounds and geometrically valid, but its 1 cm capsules are too light for the fluid drag at 0.01 s:
# MuJoCo's state blows up within a second of random actions, under either profile (RK4 in both).
THIN_SWIMMER = [0.3, 0.34, 0.92, 0.01, 0.01, 0.01]


def ball_xml(gear: float, mass: float, ctrlrange: str) -> str:
    """A ball on a vertical slide above the floor, driven by one motor (a keyframe: the screen starts there)."""
    return f"""<mujoco><option timestep="0.002"/><worldbody><geom name="floor" type="plane" size="5 5 .1"/>
      <body name="torso" pos="0 0 0.2"><joint name="z" type="slide" axis="0 0 1"/>
        <geom name="ball" type="sphere" size="0.1" mass="{mass}"/></body></worldbody>
      <actuator><motor joint="z" gear="{gear}" ctrlrange="{ctrlrange}"/></actuator>
      <keyframe><key qpos="0"/></keyframe></mujoco>"""


@pytest.mark.parametrize("name", TASK_NAMES)
@pytest.mark.parametrize("physics", ["reference", "fast"])
def test_stock_and_published_designs_pass(name, physics):
    task = get_task(name)
    assert screen(task, task.design_space.default, physics) == []
    assert screen(task, task.published_best, physics) == []


@pytest.mark.parametrize("physics", ["reference", "fast"])
def test_a_thin_light_swimmer_is_caught_naming_the_rule(physics):
    task = get_task("swimmer")
    assert task.design_space.validate(THIN_SWIMMER) == []  # every geometric rule holds
    issues = screen(task, THIN_SWIMMER, physics)
    assert [i.rule for i in issues] == ["unstable_nonfinite"]
    assert "blew up after" in issues[0].message and "larger radii" in issues[0].message
    assert screen(task, THIN_SWIMMER, physics) == issues  # deterministic


def test_exploding_velocity_and_deep_penetration_are_caught():
    task = get_task("hopper")  # only its frames per step (4) and dt are used
    fast = screen_xml(task, ball_xml(gear=1e7, mass=1e-3, ctrlrange="-1 1"))
    assert [i.rule for i in fast] == ["unstable_velocity"]
    assert "joint z reached" in fast[0].message and f"{VELOCITY_LIMIT:g}" in fast[0].message
    sunk = screen_xml(task, ball_xml(gear=1e5, mass=1.0, ctrlrange="-1 -1"))  # pushed down at full force
    assert [i.rule for i in sunk] == ["unstable_penetration"]
    assert "geom floor and geom ball interpenetrate" in sunk[0].message
    assert f"{PENETRATION_LIMIT:g} m" in sunk[0].message
    assert screen_xml(task, ball_xml(gear=100, mass=1.0, ctrlrange="-1 1")) == []


def test_the_geometric_rules_come_first():
    task = get_task("swimmer")
    bad = [0.3, 0.34, 0.92, 0.055, 0.028, 5.0]  # p6 above its bound: no rollout is attempted
    assert [i.rule for i in validate_design(task, bad)] == ["bounds"]
    assert [i.rule for i in validate_design(task, THIN_SWIMMER)] == ["unstable_nonfinite"]


def test_the_screen_takes_well_under_a_second_per_design():
    task = get_task("hopper")
    screen(task, task.design_space.default)  # MuJoCo's first model compile is not the screen's cost
    started = time.perf_counter()
    screen(task, task.published_best)
    # About 0.1 s on an idle core; the bound leaves room for this project's loaded 2-core machine.
    assert time.perf_counter() - started < 5.0


def test_unstable_designs_go_back_to_the_design_agent_and_are_counted():
    task = get_task("swimmer")
    complaints = design_validator(task, "reference")(DesignAnswer(parameters=THIN_SWIMMER))
    assert complaints is not None and len(complaints) == 1
    assert complaints[0].startswith("design = None: the simulation of this design blew up")
    assert complaints[0].endswith("[rule unstable_nonfinite]")
    assert design_validator(task)(DesignAnswer(parameters=list(task.published_best))) is None
    stats = ReliabilityStats()
    stats.count_design(DesignProposal(phase="thesis", index=0, params=None, attempts=3, errors=complaints * 3))
    stats.count_design(DesignProposal(phase="thesis", index=1, params=list(task.published_best), attempts=2,
                                      errors=complaints))
    stats.count_design(DesignProposal(phase="thesis", index=2, params=list(task.published_best)))
    assert (stats.design_proposals, stats.design_discarded, stats.design_unstable) == (3, 1, 2)


def test_the_trainer_refuses_an_unstable_design():
    task = get_task("swimmer")
    with pytest.raises(CandidateRejected) as caught:
        design_xml(task, THIN_SWIMMER, None, "fast")
    assert caught.value.part == "design"
    assert "unstable swimmer design" in str(caught.value) and "[rule unstable_nonfinite]" in str(caught.value)
