"""Roll a policy out in a CoDesignEnv and score the episodes (one jitted scan)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jp
import numpy as np
from pydantic import BaseModel

from shared.envs.codesign_env import SCORE_2D, SCORE_3D, CoDesignEnv

Policy = Callable[[jax.Array, jax.Array], jax.Array]  # (obs, rng) -> action


class RolloutSummary(BaseModel):
    """Per-episode means over the rolled-out environments."""

    s: float
    s_std: float
    s_3d: float
    s_3d_std: float
    episode_return: float
    episode_length: float
    n_envs: int
    steps: int


def random_policy(action_size: int) -> Policy:
    def act(obs: jax.Array, rng: jax.Array) -> jax.Array:
        return jax.random.uniform(rng, (action_size,), minval=-1.0, maxval=1.0)

    return act


def rollout(env: CoDesignEnv, policy: Policy, steps: int, n_envs: int = 8, seed: int = 0) -> RolloutSummary:
    """Run `n_envs` episodes of at most `steps` steps; an episode stops counting once it terminates."""

    def one_episode(rng):
        rng, reset_rng = jax.random.split(rng)
        state = env.reset(reset_rng)

        def body(carry, _):
            state, rng, active, totals = carry
            rng, act_rng = jax.random.split(rng)
            state = env.step(state, policy(state.obs, act_rng))
            step_totals = jp.stack([state.metrics[SCORE_2D], state.metrics[SCORE_3D], state.reward, 1.0])
            totals = totals + active * step_totals  # the terminating step counts, later ones do not
            active = active * (1.0 - state.done)
            return (state, rng, active, totals), None

        init = (state, rng, jp.ones(()), jp.zeros(4))
        (_, _, _, totals), _ = jax.lax.scan(body, init, None, length=steps)
        return totals

    totals = np.asarray(jax.jit(jax.vmap(one_episode))(jax.random.split(jax.random.PRNGKey(seed), n_envs)))
    return RolloutSummary(s=float(totals[:, 0].mean()), s_std=float(totals[:, 0].std()),
                          s_3d=float(totals[:, 1].mean()), s_3d_std=float(totals[:, 1].std()),
                          episode_return=float(totals[:, 2].mean()), episode_length=float(totals[:, 3].mean()),
                          n_envs=n_envs, steps=steps)
