"""What a Task is: a design space plus the physics, observation, metrics and termination it trains under.

Everything here is data or a pure JAX function of the simulator state, so the same Task serves the
environment, the reward contract (which metrics keys a reward may read) and the prompts (the
observation layout the control agent is shown).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from types import MappingProxyType
from typing import Any

import jax
import jax.numpy as jp

from shared.design_space import DesignSpace
from shared.physics import DEFAULT_PHYSICS, check_physics


@dataclass(frozen=True)
class PhysicsSettings:
    """Simulator settings: `n_frames` physics steps of `timestep` seconds per environment step.

    `iterations`, `ls_iterations`, `solver` None leave MuJoCo's defaults (Newton, 100, 50).
    `contacts` says which robot geoms collide with the floor: "all" (every geom, as the reference's
    model files write it) or "feet" (only the task's foot geoms, and the torsos that stock Brax lets
    collide: the cheaper contact set of the fast profile).
    """

    n_frames: int
    timestep: float
    iterations: int | None = None
    ls_iterations: int | None = None
    solver: str | None = None
    # Brax's MJX ant turns implicit Euler damping off; with it on, the ant's damped joints at large
    # steps make MJX blow up.
    disable_eulerdamp: bool = False
    integrator: str = "Euler"
    contacts: str = "all"
    profile: str = DEFAULT_PHYSICS

    @property
    def dt(self) -> float:
        return self.n_frames * self.timestep

    @property
    def all_collide(self) -> bool:
        return self.contacts == "all"

    def add_option(self, root) -> None:
        """Append the <option> element (with its <flag> child where needed) to an MJCF root."""
        from lxml import etree

        option = etree.SubElement(root, "option", **self.option_attrs())
        if self.disable_eulerdamp:
            etree.SubElement(option, "flag", eulerdamp="disable")

    def option_attrs(self) -> dict[str, str]:
        attrs = {"timestep": repr(self.timestep), "integrator": self.integrator}
        if self.iterations is not None:
            attrs["iterations"] = str(self.iterations)
        if self.ls_iterations is not None:
            attrs["ls_iterations"] = str(self.ls_iterations)
        if self.solver is not None:
            attrs["solver"] = self.solver
        return attrs

    def summary(self) -> dict:
        return {"profile": self.profile, "n_frames": self.n_frames, "timestep": self.timestep, "dt": self.dt,
                "integrator": self.integrator, "solver": self.solver or "Newton",
                "iterations": self.iterations if self.iterations is not None else 100,
                "ls_iterations": self.ls_iterations if self.ls_iterations is not None else 50,
                "eulerdamp": not self.disable_eulerdamp, "contacts": self.contacts}


def profiles(reference: PhysicsSettings, **fast: object) -> dict[str, PhysicsSettings]:
    """The task's two profiles: `reference`, and `fast` = reference with the `fast` overrides."""
    from dataclasses import replace

    return {"reference": reference, "fast": replace(reference, profile="fast", **fast)}


@dataclass(frozen=True)
class ObsField:
    """Observation entries [start, stop) and what they hold."""

    start: int
    stop: int
    name: str
    meaning: str

    def index_text(self) -> str:
        return f"obs[{self.start}]" if self.stop == self.start + 1 else f"obs[{self.start}:{self.stop}]"


@dataclass(frozen=True)
class MetricSpec:
    """One key of the `metrics` dict a reward program may read."""

    name: str
    shape: tuple[int, ...]
    meaning: str


@dataclass(frozen=True)
class ModelIndex:
    """Indices into the compiled model that are the same for every design of a task (same topology)."""

    geom_ids: dict[str, int] = field(default_factory=dict)


class Task(ABC):
    """One locomotion task. Subclasses fill the class attributes and the three state functions."""

    name: str
    title: str
    description: str
    design_space: DesignSpace
    # Every physics profile of the task; `physics` is the default one ("reference").
    physics_profiles: dict[str, PhysicsSettings]
    episode_length: int
    obs_fields: tuple[ObsField, ...]
    metric_specs: tuple[MetricSpec, ...]
    # Reset noise, as in the stock Brax environments: q += U(-pos, pos); qd += vel * N(0,1) or U(-vel, vel).
    reset_noise_pos: float = 0.1
    reset_noise_vel: float = 0.1
    reset_vel_gaussian: bool = True
    # qpos index of the root's height, whose reset noise only lifts (never pushes a body into the floor).
    root_z_qpos: int | None = None
    # Geoms whose contact with the floor is reported in metrics["foot_contact"], in order.
    foot_geoms: tuple[str, ...] = ()
    # The stock Brax asset this task's default design reproduces (brax/envs/assets/<name>).
    stock_xml: str = ""
    # The published best design (DESIGN.md §5), a fact the design space must accept.
    published_best: tuple[float, ...] = ()
    # Camera for pictures of a design (degrees): planar robots are seen from the side.
    render_azimuth: float = 90.0
    render_elevation: float = -15.0
    # Whether the evaluation score's 3-D variant includes height (all but the swimmer, as published).
    score_3d_includes_height: bool = True
    # The objectives of the task's Pareto hypervolume, in order (the paper's Sec. 5.3: 3-D where
    # stability informs; HalfCheetah and Swimmer use 2-D).
    hypervolume_objectives: tuple[str, ...] = ("distance", "stability", "efficiency")
    # The paper's row of Table "RL training hyperparameters" (Appendix B) plus `algorithm` and our
    # `num_evals`: services/trainer_worker/hyperparams.py builds the training profiles from it.
    paper_training: Mapping[str, Any] = MappingProxyType({})

    # ---- derived ------------------------------------------------------------------------------
    @property
    def physics(self) -> PhysicsSettings:
        return self.physics_profiles[DEFAULT_PHYSICS]

    def physics_for(self, profile: str | None = None) -> PhysicsSettings:
        """The settings of physics profile `profile` (None: the default), or UnknownPhysics."""
        return self.physics_profiles[check_physics(profile or DEFAULT_PHYSICS)]

    @property
    def obs_size(self) -> int:
        return self.obs_fields[-1].stop

    @property
    def action_size(self) -> int:
        return self.default_model.nu

    @property
    def metrics_keys(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.metric_specs)

    @cached_property
    def default_model(self):
        import mujoco

        return mujoco.MjModel.from_xml_string(self.design_space.to_xml(self.design_space.default))

    @cached_property
    def model_index(self) -> ModelIndex:
        m = self.default_model
        return ModelIndex(geom_ids={name: m.geom(name).id for name in (*self.foot_geoms, "floor")})

    def stock_reward_source(self) -> str:
        return resources.files("shared.rewards.programs").joinpath(f"{self.name}_stock.py").read_text()

    def observation_layout_text(self) -> str:
        lines = [f"{f.index_text()}: {f.name} — {f.meaning}" for f in self.obs_fields]
        return "\n".join(lines)

    def metrics_text(self) -> str:
        def shape(s: tuple[int, ...]) -> str:
            return "scalar" if not s else f"shape {s}"

        return "\n".join(f'metrics["{m.name}"] ({shape(m.shape)}): {m.meaning}' for m in self.metric_specs)

    def summary(self) -> dict:
        return {
            "name": self.name,
            "title": self.title,
            "description": self.description,
            "parameters": self.design_space.schema(),
            "default": list(self.design_space.default),
            "physics": {"n_frames": self.physics.n_frames, "timestep": self.physics.timestep, "dt": self.physics.dt,
                        "profiles": {name: p.summary() for name, p in self.physics_profiles.items()}},
            "episode_length": self.episode_length,
            "observation": [{"start": f.start, "stop": f.stop, "name": f.name, "meaning": f.meaning}
                            for f in self.obs_fields],
            "metrics": [{"name": m.name, "shape": list(m.shape), "meaning": m.meaning} for m in self.metric_specs],
        }

    # ---- state functions (pure JAX) -------------------------------------------------------------
    @abstractmethod
    def observation(self, state) -> jax.Array:
        """The policy's observation of a Brax pipeline state."""

    @abstractmethod
    def metrics(self, prev, state, action: jax.Array, dt: float) -> dict[str, jax.Array]:
        """Every documented metrics key, after a step from `prev` to `state` under `action`."""

    def is_healthy(self, state) -> jax.Array:
        """False ends the episode (stock terminations). Tasks without termination are always healthy."""
        return jp.array(True)

    def uprightness(self, state) -> jax.Array:
        """1 when the torso is upright, lower as it tips (tasks override; the swimmer stays flat)."""
        return jp.array(1.0)

    # ---- helpers shared by the tasks ----------------------------------------------------------
    def foot_contact(self, state) -> jax.Array:
        """1.0 for each foot geom touching the floor (penetration depth >= 0), else 0.0."""
        contact = state._impl.contact
        floor = self.model_index.geom_ids["floor"]
        g1, g2 = contact.geom1, contact.geom2
        touching = contact.dist <= 0.0
        feet = []
        for name in self.foot_geoms:
            gid = self.model_index.geom_ids[name]
            pair = ((g1 == gid) & (g2 == floor)) | ((g1 == floor) & (g2 == gid))
            feet.append(jp.any(pair & touching).astype(jp.float32))
        return jp.stack(feet)
