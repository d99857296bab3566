"""Domain-randomisation profiles: the perturbed models every trained candidate is also scored on.

A `PerturbationProfile` is named and versioned (results record `name@version`, so a changed profile
never passes for the old one) and says how to draw M perturbed copies of a design's compiled model:

- friction: one factor per model, uniform in `friction`, scaling every geom's friction coefficients;
- body masses: one factor per body, uniform in `mass`, scaling the body's mass and inertia together
  (a uniform change of density), the subtree masses recomputed from the scaled masses;
- actuator gear: one factor per actuator, uniform in `gear`, scaling its gear (the torque per unit
  of control);
- observation noise: Gaussian noise of standard deviation `obs_noise` added to every observation
  entry the policy sees (the metrics and S read the true state).

The factors are drawn with numpy from the profile's own `seed`, never the candidate's: every
candidate of a task meets the same M models, so their robustness figures compare. docs/evaluation.md
("Robustness") states the protocol and the figures computed from it. The profiles are plain data
(JAX is imported only by the functions that build perturbed models), so a TrainingJob validates its
profile name without importing JAX.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.tasks import TASK_NAMES

OFF = "off"  # the profile name that disables the robustness evaluation
DEFAULT = "default"  # resolves to the task's default profile


class ProfileError(ValueError):
    """An unknown or invalid perturbation profile; the message names the value and the rule."""


@dataclass(frozen=True)
class PerturbationProfile:
    name: str
    version: int
    models: int = 8  # M, perturbed models per candidate
    friction: tuple[float, float] = (0.5, 1.5)
    mass: tuple[float, float] = (0.8, 1.2)
    gear: tuple[float, float] = (0.8, 1.2)
    obs_noise: float = 0.01
    seed: int = 0
    # Episodes per perturbed model; None: the evaluation protocol's N (the budget's eval_episodes). A lever
    # for the evaluation's cost (M x N episodes), recorded in the result.
    episodes: int | None = None

    def __post_init__(self):
        if self.episodes is not None and self.episodes < 1:
            raise ProfileError(f"profile {self.name!r}: episodes = {self.episodes} must be >= 1 (or None: the "
                               "protocol's N)")
        if not 1 <= self.models <= 256:
            raise ProfileError(f"profile {self.name!r}: models = {self.models} must be between 1 and 256")
        for field in ("friction", "mass", "gear"):
            low, high = getattr(self, field)
            if not 0.0 < low <= high:
                raise ProfileError(f"profile {self.name!r}: {field} range ({low}, {high}) must satisfy 0 < low <= high")
        if not self.obs_noise >= 0.0:
            raise ProfileError(f"profile {self.name!r}: obs_noise = {self.obs_noise} must be >= 0")

    @property
    def key(self) -> str:
        """What a result records: `name@version`."""
        return f"{self.name}@{self.version}"


@dataclass(frozen=True)
class Perturbations:
    """The factors of M perturbed models (numpy, float32), one row per model."""

    friction: np.ndarray  # (M,)
    mass: np.ndarray  # (M, nbody)
    gear: np.ndarray  # (M, nu)
    obs_noise: float

    @property
    def models(self) -> int:
        return int(self.friction.shape[0])

    def describe(self, index: int) -> dict[str, float]:
        """A short, human-readable summary of perturbed model `index` (reports, dashboard)."""
        return {"friction": float(self.friction[index]), "mass_mean": float(self.mass[index].mean()),
                "gear_mean": float(self.gear[index].mean()), "obs_noise": self.obs_noise}


# The named profiles, per task. Version 1 of "dr-default" is the defaults for every task.
_DEFAULT = PerturbationProfile(name="dr-default", version=1)
PROFILES: dict[str, dict[str, PerturbationProfile]] = {
    task: {"dr-default": _DEFAULT,
           "dr-mild": PerturbationProfile(name="dr-mild", version=1, friction=(0.8, 1.2), mass=(0.9, 1.1),
                                          gear=(0.9, 1.1), obs_noise=0.005)}
    for task in TASK_NAMES
}
TASK_DEFAULTS: dict[str, str] = {task: "dr-default" for task in TASK_NAMES}


def profile_for(task: str, name: str) -> PerturbationProfile | None:
    """The task's profile called `name` ("default": the task's default; "off": None)."""
    if name == OFF:
        return None
    if task not in PROFILES:
        raise ProfileError(f"unknown task {task!r} for a perturbation profile; choose one of: {', '.join(PROFILES)}")
    if name == DEFAULT:
        name = TASK_DEFAULTS[task]
    if name not in PROFILES[task]:
        raise ProfileError(f"unknown perturbation profile {name!r} for task {task}; choose one of: "
                           f"{', '.join([DEFAULT, OFF, *PROFILES[task]])}")
    return PROFILES[task][name]


def profile_names(task: str | None = None) -> list[str]:
    names = sorted({n for by_task in PROFILES.values() for n in by_task}) if task is None else sorted(PROFILES[task])
    return [DEFAULT, OFF, *names]


def draw(profile: PerturbationProfile, nbody: int, nu: int, seed: int | None = None) -> Perturbations:
    """The profile's M perturbations for a model of `nbody` bodies and `nu` actuators; the same for the same
    (profile, seed) on every machine (numpy's PCG64). `seed` defaults to the profile's."""
    rng = np.random.default_rng([profile.seed if seed is None else seed, profile.version, nbody, nu])
    m = profile.models

    def uniform(bounds, shape):
        low, high = bounds
        return rng.uniform(low, high, size=shape).astype(np.float32)

    return Perturbations(friction=uniform(profile.friction, (m,)), mass=uniform(profile.mass, (m, nbody)),
                         gear=uniform(profile.gear, (m, nu)), obs_noise=float(profile.obs_noise))


def _subtree_matrix(parent_ids: np.ndarray) -> np.ndarray:
    """A[i, j] = 1 where body j lies in the subtree of body i (itself included)."""
    n = len(parent_ids)
    a = np.zeros((n, n), np.float32)
    for j in range(n):
        i = j
        while True:
            a[i, j] = 1.0
            if i == 0:
                break
            i = int(parent_ids[i])
    return a


def perturbed_systems(sys, perturbations: Perturbations):
    """M copies of a Brax/MJX system, stacked on a leading axis, each with its perturbation applied."""
    import jax
    import jax.numpy as jp

    p = perturbations
    subtree = jp.asarray(_subtree_matrix(np.asarray(sys.body_parentid)))

    def one(friction, mass, gear):
        body_mass = sys.body_mass * mass
        return sys.replace(geom_friction=sys.geom_friction * friction,
                           body_mass=body_mass,
                           body_inertia=sys.body_inertia * mass[:, None],
                           body_subtreemass=subtree @ body_mass,
                           actuator_gear=sys.actuator_gear * gear[:, None])

    return jax.vmap(one)(jp.asarray(p.friction), jp.asarray(p.mass), jp.asarray(p.gear))


class NoisyObservations:
    """An environment whose observations carry Gaussian noise (std `std`); everything else is `env`'s.

    The noise key lives in `state.info`, split every step, so the noise is a pure function of the
    episode's reset key."""

    KEY = "obs_noise_key"

    def __init__(self, env, std: float):
        self.env = env
        self.std = float(std)

    def __getattr__(self, name):
        return getattr(self.env, name)

    def _noisy(self, state, key):
        import jax

        key, sample = jax.random.split(key)
        noise = self.std * jax.random.normal(sample, state.obs.shape)
        return state.replace(obs=state.obs + noise, info={**state.info, self.KEY: key})

    def reset(self, rng):
        import jax

        rng, noise_key = jax.random.split(rng)
        state = self.env.reset(rng)
        return self._noisy(state, noise_key)

    def step(self, state, action):
        key = state.info[self.KEY]
        state = self.env.step(state, action)
        return self._noisy(state, key)
