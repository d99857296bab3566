"""What an experiment is: tasks × methods × search seeds, then the final evaluation and the cross-over.

The paper's two-stage protocol (docs/experiments.md): every (task, method, seed) is one search (an
ordinary run of the engine); the best design–reward pair of each search is retrained `repeats`
times with fresh seeds; the cross-over study retrains {Default, D2C} morphology × {Default, D2C}
reward per task. Specs are TOML or YAML files (`load_spec`); errors name the file, the field and
the rule.
"""

from __future__ import annotations

import hashlib
import re
import secrets
import time
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from services.orchestrator.engine.spec import Method, RunSpec
from shared.physics import DEFAULT_PHYSICS, PHYSICS_HELP, check_physics
from shared.robustness import DEFAULT as DEFAULT_ROBUSTNESS
from shared.robustness import ProfileError, profile_for
from shared.tasks import TASK_NAMES

MAX_SEED = 2**31 - 1
# Experiment ids prefix the search runs' ids (`<id>.<task>.<method>.s<seed>`), which must fit the
# runs table and the API's run-id pattern (64 characters): hence 24 here and no dots.
EXPERIMENT_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,23}$"
_EXPERIMENT_ID = re.compile(EXPERIMENT_ID_PATTERN)
# Fields that say how to compute, not what: they may change when an experiment is resumed.
EXECUTION_FIELDS = frozenset({"trainer", "max_batch"})
PAPER_METHODS = (Method.D2C, Method.EUREKA, Method.BO, Method.ROBOMORE, Method.DEFAULT)

Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]


class SpecError(ValueError):
    """A spec file that cannot be used; the message names the file, the field and the rule."""


class ExperimentSpec(BaseModel):
    """One experiment. Defaults are the paper's: D2C, Eureka, BO, RoboMoRe and Default, 3 search seeds,
    5 rounds of 4 designs × 4 rewards, the paper's training budget, 5 final repeats, cross-over on."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Annotated[str, Field(min_length=1, max_length=200)]
    tasks: Annotated[list[str], Field(min_length=1)]
    methods: Annotated[list[Method], Field(min_length=1)] = Field(default_factory=lambda: list(PAPER_METHODS))
    seeds: Annotated[list[Seed], Field(min_length=1, max_length=100)] = Field(default_factory=lambda: [0, 1, 2])
    rounds: Annotated[int, Field(ge=1, le=100)] = 5
    designs: Annotated[int, Field(ge=1, le=64, description="N_m: synthesis designs per round")] = 4
    rewards: Annotated[int, Field(ge=1, le=64, description="N_r: reward programs per design")] = 4
    budget: Literal["smoke", "paper"] = "paper"
    llm: Annotated[str, Field(min_length=1)] = "offline"
    top_k: Annotated[int, Field(ge=1, le=50)] = 5
    design_repairs: Annotated[int, Field(ge=0, le=5)] = 2
    reward_repairs: Annotated[int, Field(ge=0, le=5)] = 2
    repeats: Annotated[int, Field(ge=1, le=100, description="R: final-evaluation retrainings per pair")] = 5
    crossover: bool = True
    physics: str = Field(DEFAULT_PHYSICS, description=PHYSICS_HELP)
    robustness: str = Field(DEFAULT_ROBUSTNESS, description="the perturbed-physics evaluation of every trained "
                                                             "candidate (a shared.robustness profile, or off)")
    trainer: Literal["local", "batched"] = "batched"
    max_batch: Annotated[int, Field(ge=1, le=4096, description="jobs per trainer call (default: all of a "
                                                               "task's retrainings at once)")] | None = None

    @field_validator("tasks")
    @classmethod
    def _known_tasks(cls, value: list[str]) -> list[str]:
        for name in value:
            if name not in TASK_NAMES:
                raise ValueError(f"unknown task {name!r}; choose from: {', '.join(TASK_NAMES)}")
        _no_duplicates(value)
        return value

    @field_validator("physics")
    @classmethod
    def _known_physics(cls, value: str) -> str:
        return check_physics(value)

    @field_validator("methods")
    @classmethod
    def _methods_with_default(cls, value: list[Method]) -> list[Method]:
        _no_duplicates([m.value for m in value])
        # Normalisation divides by the Default score of the same seed, so Default always runs.
        return value if Method.DEFAULT in value else [*value, Method.DEFAULT]

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, value: list[int]) -> list[int]:
        _no_duplicates(value)
        return value

    @model_validator(mode="after")
    def _robustness_profile_for_every_task(self):
        for task in self.tasks:
            try:
                profile_for(task, self.robustness)
            except ProfileError as exc:
                raise ValueError(f"robustness: {exc}") from None
        return self

    @model_validator(mode="after")
    def _crossover_needs_d2c(self):
        if self.crossover and Method.D2C not in self.methods:
            raise ValueError("crossover = true needs d2c among methods (its D2C morphology and reward come from "
                             "the best D2C search); add d2c or set crossover = false")
        return self

    def run_spec(self, task: str, method: Method | str, seed: int) -> RunSpec:
        """The search of (task, method, seed): an ordinary run of the engine."""
        return RunSpec(task=task, method=Method(method), seed=seed, rounds=self.rounds, designs=self.designs,
                       rewards=self.rewards, budget=self.budget, llm=self.llm, top_k=self.top_k,
                       design_repairs=self.design_repairs, reward_repairs=self.reward_repairs,
                       physics=self.physics, robustness=self.robustness)

    def identity(self) -> dict[str, Any]:
        """What must be equal for a rerun to continue a stored experiment (everything but how to compute)."""
        return self.model_dump(mode="json", exclude=set(EXECUTION_FIELDS))

    def searches(self) -> list[tuple[str, Method, int]]:
        """Every (task, method, seed) search, in the order they run: per task Default first, so each seed's
        normaliser is there as soon as possible."""
        ordered = [Method.DEFAULT, *[m for m in self.methods if m is not Method.DEFAULT]]
        return [(task, method, seed) for task in self.tasks for method in ordered for seed in self.seeds]


def _no_duplicates(values: list) -> None:
    seen: set = set()
    for v in values:
        if v in seen:
            raise ValueError(f"{v!r} is listed twice; list each once")
        seen.add(v)


# ---- the seed rule of the retrainings ----------------------------------------------------------------
def repeat_seeds(search_seed: int, repeats: int) -> list[int]:
    """Fresh training seeds for the final evaluation of a pair found with `search_seed`.

    Derived by hashing (search seed, repeat), so they are reproducible, differ between repeats and
    have nothing in common with the engine's arithmetic candidate seeds of the search. The same
    search seed gives every method the same R seeds (common random numbers), and the cross-over's
    four conditions all use the seeds of the D2C pair's search seed.
    """
    out: list[int] = []
    counter = 0
    while len(out) < repeats:
        digest = hashlib.sha256(f"d2c/retrain/{search_seed}/{len(out)}/{counter}".encode()).digest()
        seed = int.from_bytes(digest[:8], "big") % MAX_SEED
        if seed in out or seed == search_seed:
            counter += 1  # vanishingly rare; keeps the seeds distinct
            continue
        out.append(seed)
        counter = 0
    return out


# ---- ids ---------------------------------------------------------------------------------------------
def new_experiment_id() -> str:
    return f"exp-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{secrets.token_hex(2)}"


def check_experiment_id(experiment_id: str) -> str:
    if not _EXPERIMENT_ID.match(experiment_id):
        raise ValueError(f"experiment id {experiment_id!r} must be 1 to 24 letters, digits, '_' or '-', starting "
                         "with a letter or digit (it prefixes the ids of the experiment's runs)")
    return experiment_id


def search_run_id(experiment_id: str, task: str, method: Method | str, seed: int) -> str:
    """Deterministic, so a rerun of the experiment finds its searches again."""
    return f"{check_experiment_id(experiment_id)}.{task}.{Method(method).value}.s{seed}"


# ---- loading -----------------------------------------------------------------------------------------
def read_spec_file(path: str | Path) -> dict[str, Any]:
    """The file's top-level mapping (TOML by `.toml`, YAML by `.yaml`/`.yml`)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".yaml", ".yml"):
        raise SpecError(f"{path}: unknown spec format {suffix or '(no extension)'!r}; use .toml, .yaml or .yml")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    if suffix == ".toml":
        try:
            data: Any = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise SpecError(f"{path}: not valid TOML: {exc}") from None
    else:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise SpecError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SpecError(f"{path}: the spec must be a mapping of fields (name, tasks, methods, ...), got "
                        f"{type(data).__name__}")
    return data


def parse_spec(data: Mapping[str, Any], source: str = "spec") -> ExperimentSpec:
    try:
        return ExperimentSpec.model_validate(dict(data))
    except ValidationError as exc:
        raise SpecError(f"{source}: {_first_error(exc)}") from None


def load_spec(path: str | Path) -> ExperimentSpec:
    return parse_spec(read_spec_file(path), str(path))


def implied_notes(data: Mapping[str, Any]) -> list[str]:
    """What the spec adds to what the file says (shown to the user)."""
    methods = data.get("methods")
    if isinstance(methods, list) and "default" not in [str(m) for m in methods]:
        return ["methods: added default (normalisation divides by the Default score of each seed)"]
    return []


def _first_error(exc: ValidationError) -> str:
    error = exc.errors()[0]
    location = ".".join(str(part) for part in error["loc"]) or "spec"
    if error["type"] == "extra_forbidden":
        allowed = ", ".join(ExperimentSpec.model_fields)
        return f"{location}: unknown field (allowed: {allowed})"
    if error["type"] == "missing":
        return f"{location}: required field is missing"
    message = error["msg"].removeprefix("Value error, ")
    shown = error.get("input")
    got = "" if isinstance(shown, dict) or shown is None else f" (got {shown!r})"
    return f"{location}: {message}{got}"
