"""Turn a job's design (parameter vector or MJCF text) into the XML to train, or refuse it.

A parameter vector must pass the task's design space (bounds, geometry, healthy start), and every
design the physics stability screen (shared.stability: a short random-action rollout). A raw
XML document is accepted only when MuJoCo compiles it and it has the task's topology: the same
bodies, joints, actuators and geoms, in the same order (the task's observation, metrics and
termination index them), the task's timestep, and an initial-pose keyframe (the environment
starts every episode from `key_qpos[0]`).
"""

from __future__ import annotations

from services.trainer_worker.errors import CandidateRejected
from shared.stability import screen_xml


def design_xml(task, params: list[float] | None, xml: str | None, physics: str | None = None) -> str:
    if params is not None:
        issues = task.design_space.validate(params)
        if issues:
            raise CandidateRejected(
                "design", f"invalid {task.name} design: " + "; ".join(f"{i.message} [rule {i.rule}]" for i in issues),
                [i.model_dump() for i in issues])
        xml = task.design_space.to_xml(params, physics)
    else:
        assert xml is not None
        check_xml(task, xml)
    unstable = screen_xml(task, xml)
    if unstable:
        raise CandidateRejected(
            "design", f"unstable {task.name} design: " + "; ".join(f"{i.message} [rule {i.rule}]" for i in unstable),
            [i.model_dump() for i in unstable])
    return xml


def _reject(task, rule: str, message: str):
    raise CandidateRejected("design", f"invalid {task.name} XML: {message} [rule {rule}]",
                            [{"param": "xml", "value": None, "rule": rule, "message": message}])


def check_xml(task, xml: str) -> None:
    import mujoco

    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        _reject(task, "compiles", f"MuJoCo cannot compile it: {str(exc).strip().splitlines()[0][:200]}")
    reference = task.default_model

    def names(m, kind: str, count: int) -> list[str]:
        return [getattr(m, kind)(i).name for i in range(count)]

    for kind, attr in (("body", "nbody"), ("joint", "njnt"), ("geom", "ngeom"), ("actuator", "nu")):
        got, want = names(model, kind, getattr(model, attr)), names(reference, kind, getattr(reference, attr))
        if got != want:
            _reject(task, "topology", f"its {kind}s {got[:12]} differ from the {task.name} topology {want[:12]} "
                                      f"(same names, same order required)")
    for field in ("jnt_type", "dof_jntid"):
        if list(getattr(model, field)) != list(getattr(reference, field)):
            _reject(task, "topology", f"its joint structure ({field}) differs from the {task.name} topology")
    if abs(model.opt.timestep - task.physics.timestep) > 1e-12:
        _reject(task, "timestep", f"timestep = {model.opt.timestep:g} s, but {task.name} trains at "
                                  f"{task.physics.timestep:g} s (set <option timestep=\"{task.physics.timestep!r}\"/>)")
    if model.nkey < 1:
        _reject(task, "keyframe", "it has no <keyframe><key qpos=.../></keyframe>; the first keyframe is the "
                                  "initial pose of every episode")
