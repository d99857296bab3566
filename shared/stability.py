"""The physics stability screen: a design whose body blows up under random actions never reaches training.

A design can pass every geometric rule and still be unsimulable: a thin, light limb driven by a
strong motor, a capsule that starts inside another, a body that sinks through the floor. Trained,
such a design wastes its slot ("training diverged: non-finite evaluation sums"). The screen rolls
the design out on the CPU with MuJoCo (the same MJCF the trainer compiles, the same timestep,
frames per step, integrator and solver) under uniformly random actions, from the design's initial
pose, for a fraction of an episode, and reports the first broken rule as a `DesignIssue`:

- `unstable_nonfinite`: position, velocity or acceleration became NaN, infinite or huge (MuJoCo's
  own blow-up warnings);
- `unstable_velocity`: some joint velocity exceeded VELOCITY_LIMIT (m/s or rad/s): the integrator
  is amplifying, not the motors accelerating (the fastest trained gaits stay below 50);
- `unstable_penetration`: some robot geom sank more than PENETRATION_LIMIT into the floor or into
  another geom: the contact solver lost hold of it.

It takes tens of milliseconds per design on an idle core (a few hundred on this project's loaded
2-core machine; tests/test_stability.py bounds it) and is deterministic for a given seed.
`validate_design` is the one entry point the agents' self-repair loop, the search methods and the
trainers use: the design space's rules first, then the screen.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from shared.design_space import DesignIssue

VELOCITY_LIMIT = 1000.0
# Soft contacts at the ant's 0.02 s step let even the stock ant's shins sink 0.14 m under random full
# torques (measured, docs/physics.md); a body half a metre into the floor is falling through it.
PENETRATION_LIMIT = 0.5  # metres
SCREEN_STEPS = 50  # environment steps per episode (each task.physics.n_frames physics steps)
SCREEN_EPISODES = 2
STABILITY_RULES = ("unstable_nonfinite", "unstable_velocity", "unstable_penetration")


def _issue(rule: str, message: str) -> DesignIssue:
    return DesignIssue(param="design", value=None, rule=rule, message=message)


def screen_xml(task, xml: str, *, steps: int = SCREEN_STEPS, episodes: int = SCREEN_EPISODES,
               seed: int = 0) -> list[DesignIssue]:
    """[] if the MJCF `xml` of `task` stays finite, slow and out of the floor under random actions, else the
    first broken rule (one issue)."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(xml)
    # MuJoCo prints "WARNING: Nan, Inf or huge value ..." and silently resets the state when a step blows
    # up; the screen reads the warning counters instead, without the print.
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda message: None)
    try:
        return _rollout(task, model, steps, episodes, seed)
    finally:
        mujoco.set_mju_user_warning(previous)


BLOW_UP_WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQVEL", "mjWARN_BADQPOS")


def _rollout(task, model, steps: int, episodes: int, seed: int) -> list[DesignIssue]:
    import mujoco

    data = mujoco.MjData(model)
    blow_ups = [int(getattr(mujoco.mjtWarning, w)) for w in BLOW_UP_WARNINGS]
    rng = np.random.default_rng(seed)
    low, high = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    frames = task.physics.n_frames
    for episode in range(episodes):
        mujoco.mj_resetDataKeyframe(model, data, 0)
        for step in range(steps):
            data.ctrl[:] = rng.uniform(low, high)
            mujoco.mj_step(model, data, nstep=frames)
            when = f"after {step + 1} random-action steps ({(step + 1) * task.physics.dt:.2f} s) of episode {episode + 1}"
            blew_up = any(data.warning[w].number for w in blow_ups)
            if blew_up or not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
                return [_issue("unstable_nonfinite",
                               f"the simulation of this design blew up {when}: its state became non-finite. "
                               f"Thicker or shorter limbs (larger radii) make it heavier and stiffer to simulate")]
            speed = float(np.max(np.abs(data.qvel))) if model.nv else 0.0
            if speed > VELOCITY_LIMIT:
                dof = int(np.argmax(np.abs(data.qvel)))
                joint = model.joint(int(model.dof_jntid[dof])).name or f"dof {dof}"
                return [_issue("unstable_velocity",
                               f"joint {joint} reached {speed:.3g} (m/s or rad/s) {when}, above the stability limit "
                               f"{VELOCITY_LIMIT:g}: the body is too light for its motors; thicken its thinnest "
                               f"limbs (larger radii) or shorten them")]
            if data.ncon:
                depth = -float(np.min(data.contact.dist[:data.ncon]))
                if depth > PENETRATION_LIMIT:
                    c = data.contact[int(np.argmin(data.contact.dist[:data.ncon]))]
                    pair = f"{_geom(model, c.geom1)} and {_geom(model, c.geom2)}"
                    return [_issue("unstable_penetration",
                                   f"{pair} interpenetrate by {depth:.3f} m {when}, more than the stability limit "
                                   f"{PENETRATION_LIMIT:g} m: the contact cannot hold this body; make the parts "
                                   f"that touch thicker or the body lighter")]
    return []


def _geom(model, g: int) -> str:
    name = model.geom(int(g)).name
    return f"geom {name}" if name else f"geom {int(g)}"


def screen(task, params: Sequence[float], physics: str | None = None, **kwargs) -> list[DesignIssue]:
    """The stability screen of a valid parameter vector under physics profile `physics`."""
    return screen_xml(task, task.design_space.to_xml(params, physics), **kwargs)


def validate_design(task, params: Sequence[object], physics: str | None = None) -> list[DesignIssue]:
    """The design space's rules, then (only for a vector that passes them) the stability screen."""
    issues = task.design_space.validate(params)
    if issues:
        return issues
    return screen(task, [float(x) for x in params], physics)


def is_stability_issue(text: str) -> bool:
    """Whether a validator message (`... [rule R]`) names a stability rule."""
    return any(f"[rule {rule}]" in text for rule in STABILITY_RULES)


__all__ = ["PENETRATION_LIMIT", "SCREEN_STEPS", "STABILITY_RULES", "VELOCITY_LIMIT", "is_stability_issue",
           "screen", "screen_xml", "validate_design"]
