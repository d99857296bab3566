"""Make brax 0.14.2's `brax.training` run on current JAX (>= 0.10). The only shim lives here.

brax 0.14.2 (the latest release) replicates its training state with `jax.device_put_replicated`,
which JAX removed. PPO's and SAC's `train` call it once, on the pytree of the freshly initialised
training state, and then feed the result to `jax.pmap`-ped functions. We provide the same
contract: a pytree whose every leaf gains a leading axis of length `len(devices)`, with one copy
on each device, laid out as a sharded array over a one-axis mesh (the layout the pmap of current
JAX consumes). Nothing else in brax needs patching for the MJX pipeline we use.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import shared.quiet_imports  # noqa: F401  (must run before brax and mujoco.mjx are imported)

# isort: split
import jax
import jax.numpy as jp
import numpy as np

_INSTALLED_BY_US = "_d2c_brax_compat"


def device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """One copy of every leaf of `x` per device, stacked on a new leading axis (the removed JAX API)."""
    devices = list(devices)
    if not devices:
        raise ValueError("device_put_replicated needs at least one device, got an empty list")
    mesh = jax.sharding.Mesh(np.array(devices), ("replica",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replica"))

    def replicate(leaf):
        leaf = jp.asarray(leaf)
        stacked = jp.broadcast_to(leaf[None], (len(devices), *leaf.shape))
        return jax.device_put(stacked, sharding)

    return jax.tree_util.tree_map(replicate, x)


def install() -> bool:
    """Provide `jax.device_put_replicated` where this JAX lacks it. Returns whether the shim is active.

    Idempotent; a JAX that still has its own function keeps it.
    """
    existing = getattr(jax, "device_put_replicated", None)
    if existing is not None:
        return bool(getattr(existing, _INSTALLED_BY_US, False))
    setattr(device_put_replicated, _INSTALLED_BY_US, True)
    jax.device_put_replicated = device_put_replicated  # type: ignore[attr-defined]
    return True


def is_installed() -> bool:
    return bool(getattr(getattr(jax, "device_put_replicated", None), _INSTALLED_BY_US, False))


def keep_metric_keys(env):
    """Wrap a Brax env so that `step` keeps every key the incoming state's metrics carried.

    Brax's `EvalWrapper` adds `metrics["reward"]` at reset and expects the key to survive `step`
    (stock Brax envs update `state.metrics` in place); `CoDesignEnv.step` builds a fresh dict, so
    without this the evaluator's scan fails with a carry-structure mismatch.
    """
    from brax.envs.base import Wrapper

    class KeepMetricKeys(Wrapper):
        def step(self, state, action):
            nstate = self.env.step(state, action)
            return nstate.replace(metrics={**state.metrics, **nstate.metrics})

    return KeepMetricKeys(env)
