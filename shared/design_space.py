"""Design spaces: a task's editable morphology parameters, their rules, and the MJCF they render to.

A DesignSpace turns a parameter vector into MuJoCo XML. It validates first (count, finite
numbers, bounds, then the task's own geometric rules) so that an invalid vector never reaches
MuJoCo, then builds the model with lxml and applies the initial-height rule: the whole robot is
lifted so that, in its initial pose, its lowest point rests `FLOOR_CLEARANCE` above the floor.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from lxml import etree
from pydantic import BaseModel

# The lowest point of every design starts this far above the floor (metres).
FLOOR_CLEARANCE = 0.002


@dataclass(frozen=True)
class Parameter:
    """One editable design parameter, as the design agent sees it."""

    name: str
    meaning: str
    unit: str
    low: float
    high: float

    def as_dict(self) -> dict:
        return {"name": self.name, "meaning": self.meaning, "unit": self.unit, "low": self.low, "high": self.high}


class DesignIssue(BaseModel):
    """One broken rule: which parameter, its value, the rule's name and a sentence for people and LLMs."""

    param: str
    value: float | str | None
    rule: str
    message: str


class InvalidDesign(ValueError):
    """Raised when a parameter vector breaks the design space's rules."""

    def __init__(self, task: str, issues: list[DesignIssue]):
        self.task = task
        self.issues = issues
        super().__init__(f"invalid {task} design: " + "; ".join(i.message for i in issues))


def shown(value: object, limit: int = 40) -> str:
    """`repr` of a value for a message, cut to `limit` characters; never raises (an integer of more digits
    than str() converts is shown by its size)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        bits = value.bit_length()
        digits = len(str(abs(value))) if bits < 14_000 else int(bits * 0.30103) + 1  # str() stops at 4300 digits
        text = f"an integer of {digits:,} digits"
    else:
        try:
            text = repr(value)
        except Exception:  # noqa: BLE001 - only for messages
            text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def as_float(value: int | float | np.integer | np.floating) -> float:
    """float(value), or inf for an integer too large for a float (so the finiteness rule reports it)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def segment_length(*delta: float) -> float:
    return math.sqrt(sum(d * d for d in delta))


def fmt(*values: float) -> str:
    """MJCF attribute text for a vector (repr-precise, so XML round-trips exactly)."""
    return " ".join(repr(float(v)) for v in values)


class DesignSpace(ABC):
    """Parametric morphology of one task: schema, default, validation, MJCF."""

    task: str
    parameters: tuple[Parameter, ...]
    default: tuple[float, ...]
    # Joint angles (radians, by joint name) of the initial pose, where not zero.
    initial_joint_angles: dict[str, float] = {}

    # ---- schema -------------------------------------------------------------------------------
    @property
    def size(self) -> int:
        return len(self.parameters)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.parameters]

    def schema(self) -> list[dict]:
        return [p.as_dict() for p in self.parameters]

    # ---- validation ---------------------------------------------------------------------------
    def validate(self, params: Sequence[object]) -> list[DesignIssue]:
        """All broken rules of `params` (empty when valid). Generic rules first, then the task's."""
        if isinstance(params, str | bytes) or not isinstance(params, Sequence | np.ndarray):
            return [DesignIssue(param="parameters", value=shown(params, 80), rule="type",
                                message=f"parameters must be a list of {self.size} numbers, got {type(params).__name__}")]
        values = list(params)
        if len(values) != self.size:
            return [DesignIssue(param="parameters", value=len(values), rule="count",
                                message=f"{self.task} takes exactly {self.size} parameters "
                                        f"({self.names[0]}..{self.names[-1]}), got {len(values)}")]
        issues: list[DesignIssue] = []
        for spec, raw in zip(self.parameters, values, strict=True):
            if isinstance(raw, bool) or not isinstance(raw, int | float | np.integer | np.floating):
                issues.append(DesignIssue(param=spec.name, value=shown(raw), rule="number",
                                          message=f"{spec.name} ({spec.meaning}) must be a number, got {shown(raw, 80)}"))
                continue
            v = as_float(raw)
            if not math.isfinite(v):
                got = shown(raw) if isinstance(raw, int | np.integer) else str(v)
                issues.append(DesignIssue(param=spec.name, value=got, rule="finite",
                                          message=f"{spec.name} ({spec.meaning}) must be a finite number, got {got}"))
            elif not spec.low <= v <= spec.high:
                issues.append(DesignIssue(param=spec.name, value=v, rule="bounds",
                                          message=f"{spec.name} ({spec.meaning}) = {v:g} is outside its bounds "
                                                  f"[{spec.low:g}, {spec.high:g}] {spec.unit}"))
        if issues:
            return issues
        return self.geometric_issues(tuple(as_float(v) for v in values))

    def check(self, params: Sequence[object]) -> tuple[float, ...]:
        """The vector as floats, or InvalidDesign naming every broken rule."""
        issues = self.validate(params)
        if issues:
            raise InvalidDesign(self.task, issues)
        return tuple(float(v) for v in params)  # type: ignore[arg-type]

    @abstractmethod
    def geometric_issues(self, v: tuple[float, ...]) -> list[DesignIssue]:
        """Task rules on an in-bounds vector: positivity, ordering, radius vs. segment, ..."""

    # Helpers for the task rules, so that messages read the same in every task.
    def _issue(self, index: int, value: float, rule: str, message: str) -> DesignIssue:
        return DesignIssue(param=self.parameters[index].name, value=value, rule=rule, message=message)

    def positive(self, v: tuple[float, ...], indices: Sequence[int]) -> list[DesignIssue]:
        return [self._issue(i, v[i], "positive",
                            f"{self.parameters[i].name} ({self.parameters[i].meaning}) must be > 0, got {v[i]:g}")
                for i in indices if not v[i] > 0]

    def radius_below_length(self, v: tuple[float, ...], radius_index: int, length: float,
                            segment: str) -> list[DesignIssue]:
        r = v[radius_index]
        if r < length:
            return []
        name = self.parameters[radius_index].name
        return [self._issue(radius_index, r, "radius_lt_length",
                            f"{name} (radius of the {segment}) = {r:g} must be smaller than the {segment}'s "
                            f"length {length:.4g}")]

    # ---- MJCF ---------------------------------------------------------------------------------
    # The task's physics profiles (shared.tasks.base.PhysicsSettings by name); set by each task module.
    physics_profiles: dict = {}

    def physics_settings(self, physics: str | None):
        from shared.physics import DEFAULT_PHYSICS, check_physics

        return self.physics_profiles[check_physics(physics or DEFAULT_PHYSICS)]

    @abstractmethod
    def build(self, v: tuple[float, ...], physics) -> etree._Element:
        """The <mujoco> element for a valid vector under `physics` (PhysicsSettings), before the
        initial-height rule."""

    def root_body(self, root: etree._Element) -> etree._Element:
        """The body whose position the initial-height rule shifts: every template's `torso`."""
        return root.find("worldbody/body[@name='torso']")

    def to_xml(self, params: Sequence[object], physics: str | None = None) -> str:
        """Validated, floor-placed MJCF text with an `init` keyframe holding the initial pose, under
        physics profile `physics` (None: the default, "reference")."""
        return etree.tostring(self.to_tree(params, physics), pretty_print=True, encoding="unicode")

    def to_tree(self, params: Sequence[object], physics: str | None = None) -> etree._Element:
        settings = self.physics_settings(physics)
        v = self.check(params)
        root = self.build(v, settings)
        lift = FLOOR_CLEARANCE - self._lowest_point(root)
        body = self.root_body(root)
        pos = [float(x) for x in body.get("pos", "0 0 0").split()]
        pos[2] += lift
        body.set("pos", fmt(*pos))
        self._add_init_keyframe(root)
        return root

    def _posed(self, root: etree._Element):
        import mujoco

        model = mujoco.MjModel.from_xml_string(etree.tostring(root, encoding="unicode"))
        data = mujoco.MjData(model)
        data.qpos[:] = model.qpos0
        for joint, angle in self.initial_joint_angles.items():
            data.qpos[model.joint(joint).qposadr[0]] = angle
        mujoco.mj_kinematics(model, data)
        return model, data

    def _lowest_point(self, root: etree._Element) -> float:
        """Lowest world z of any robot geom (not the floor) in the initial pose."""
        import mujoco

        model, data = self._posed(root)
        lowest = math.inf
        for g in range(model.ngeom):
            if model.geom_bodyid[g] == 0:  # world geoms: the floor
                continue
            gtype, size = model.geom_type[g], model.geom_size[g]
            center, axis = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)[:, 2]
            if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
                low = center[2] - size[0]
            elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
                low = center[2] - abs(axis[2]) * size[1] - size[0]
            else:  # boxes, cylinders, ... are not used by the templates; bound by the bounding radius
                low = center[2] - model.geom_rbound[g]
            lowest = min(lowest, float(low))
        return lowest

    def _add_init_keyframe(self, root: etree._Element) -> None:
        model, data = self._posed(root)
        keyframe = root.find("keyframe")
        if keyframe is None:
            keyframe = etree.SubElement(root, "keyframe")
        etree.SubElement(keyframe, "key", name="init", qpos=fmt(*data.qpos))
