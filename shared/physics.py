"""The physics profiles a run may choose (imports neither JAX nor MuJoCo, so job and spec models may use it).

"reference" is the published model files' effective physics: their MJCF templates plus the
run-time overrides of their env classes (docs/physics.md lists them task by task). "fast" keeps
cheaper settings where they were measured faster (explicit Euler, fewer solver iterations, only the
feet colliding). Both share each task's timestep and frame count, so dt, episode time and S mean
the same under either; S values are comparable only within one profile (docs/deviations.md).
"""

from __future__ import annotations

PHYSICS_PROFILES = ("reference", "fast")
DEFAULT_PHYSICS = "reference"
PHYSICS_HELP = ("physics profile: reference (the published model files' integrator, contacts and solver; "
                "default) or fast (cheaper settings where measured faster; docs/physics.md)")


class UnknownPhysics(ValueError):
    def __init__(self, name: object):
        self.name = name
        super().__init__(f"unknown physics profile {name!r}; choose one of: {', '.join(PHYSICS_PROFILES)}")


def check_physics(name: object) -> str:
    """`name` if it is a physics profile, else UnknownPhysics naming the value and the choices."""
    if name not in PHYSICS_PROFILES:
        raise UnknownPhysics(name)
    return name  # type: ignore[return-value]
