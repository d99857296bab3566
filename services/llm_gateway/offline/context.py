"""The machine-readable ``context`` the offline agents answer from (contract: docs/gateway.md).

Unknown keys are ignored, so the engine may send one context to an LLM-backed and an offline run alike.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from services.llm_gateway.errors import OfflineContextError

FORWARD_KEYS = ("forward_reward", "forward_velocity", "x_velocity", "vx", "forward_vel")
UPRIGHT_KEYS = ("up_z", "upright", "uprightness", "torso_up_z")
HEIGHT_KEYS = ("torso_height", "height", "torso_z", "z")


class _Context(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)

    task: str = "task"


class ParameterSpec(BaseModel):
    """One design parameter and its bounds; ``default`` is the stock-equivalent value."""

    model_config = ConfigDict(extra="ignore", frozen=True)

    name: str = Field(min_length=1)
    low: float
    high: float
    default: float | None = None

    @model_validator(mode="after")
    def _ordered(self) -> ParameterSpec:
        if not self.low < self.high:
            raise ValueError(f"parameter {self.name!r}: low={self.low} must be < high={self.high}")
        if self.default is not None and not self.low <= self.default <= self.high:
            raise ValueError(
                f"parameter {self.name!r}: default={self.default} lies outside [{self.low}, {self.high}]"
            )
        return self


class ArchiveEntry(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)

    parameters: list[float]
    score: float | None = None
    round: int | None = None
    description: str | None = None


def _check_length(name: str, values: list[float] | None, size: int) -> None:
    if values is not None and len(values) != size:
        raise ValueError(f"{name} has {len(values)} values but the design space has {size} parameters")


class DesignContext(_Context):
    parameters: list[ParameterSpec] = Field(min_length=1)
    best: list[float] | None = None
    best_score: float | None = None
    archive: list[ArchiveEntry] = Field(default_factory=list)
    thesis: list[float] | None = None
    critique: str | None = None
    step: float | None = Field(default=None, gt=0, le=1, description="ES step, a fraction of each range")

    @model_validator(mode="after")
    def _lengths(self) -> DesignContext:
        size = len(self.parameters)
        _check_length("best", self.best, size)
        _check_length("thesis", self.thesis, size)
        for i, entry in enumerate(self.archive):
            _check_length(f"archive[{i}].parameters", entry.parameters, size)
        return self


class PhysicsSummary(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)

    total_mass: float = Field(gt=0)
    com_height: float
    support_width: float = Field(gt=0, description="lateral extent of the ground contacts")
    limb_ratio: float | None = Field(default=None, gt=0, description="distal / proximal limb length")


class CritiqueContext(_Context):
    physics: PhysicsSummary
    reference_physics: PhysicsSummary | None = None
    design: list[float] | None = None


class RewardContext(_Context):
    metrics_keys: list[str] = Field(min_length=1)
    forward_key: str | None = None
    upright_key: str | None = None
    height_key: str | None = None
    target_height: float | None = None
    critique: str | None = None
    function_name: str = "compute_reward"

    @field_validator("function_name")
    @classmethod
    def _identifier(cls, value: str) -> str:
        if not value.isidentifier():
            raise ValueError(f"function_name={value!r} is not a Python identifier")
        return value

    @model_validator(mode="after")
    def _keys_known(self) -> RewardContext:
        for field in ("forward_key", "upright_key", "height_key"):
            key = getattr(self, field)
            if key is not None and key not in self.metrics_keys:
                raise ValueError(f"{field}={key!r} is not one of metrics_keys {self.metrics_keys}")
        return self

    def forward_candidates(self) -> list[str]:
        if self.forward_key is not None:
            return [self.forward_key]
        return [k for k in FORWARD_KEYS if k in self.metrics_keys]

    def upright(self) -> str | None:
        if self.upright_key is not None:
            return self.upright_key
        return next((k for k in UPRIGHT_KEYS if k in self.metrics_keys), None)

    def height(self) -> str | None:
        if self.target_height is None:
            return None
        if self.height_key is not None:
            return self.height_key
        return next((k for k in HEIGHT_KEYS if k in self.metrics_keys), None)


class JudgeContext(_Context):
    persona: Literal["speed", "stability", "efficiency", "novelty"]
    metrics: dict[str, float] = Field(default_factory=dict)
    evaluation: dict[str, float] = Field(default_factory=dict)
    reference: dict[str, float] = Field(default_factory=dict)
    episode_limit: float | None = Field(default=None, gt=0)
    design: list[float] | None = None
    parameters: list[ParameterSpec] | None = None
    archive: list[ArchiveEntry] = Field(default_factory=list)

    @field_validator("persona", mode="before")
    @classmethod
    def _lower(cls, value: Any) -> Any:
        return value.lower() if isinstance(value, str) else value

    @model_validator(mode="after")
    def _novelty_needs_design(self) -> JudgeContext:
        if self.persona == "novelty" and self.parameters is not None and self.design is not None:
            _check_length("design", self.design, len(self.parameters))
        return self

    def observed(self) -> dict[str, float]:
        return {**self.metrics, **self.evaluation}


class ReflectionContext(_Context):
    archive: list[ArchiveEntry] = Field(min_length=1)
    parameters: list[ParameterSpec] | None = None


C = TypeVar("C", bound=_Context)


def parse_context(model: type[C], role: str, context: Mapping[str, Any]) -> C:
    """Validate ``context`` for ``role``; a broken contract raises OfflineContextError naming the keys."""
    try:
        return model.model_validate(dict(context))
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or '(context)'}: {err['msg']}" for err in exc.errors()
        )
        raise OfflineContextError(
            f"offline {role!r} agent cannot use this context ({problems}); see docs/gateway.md"
        ) from None
