"""The evaluation protocol: N episodes of a trained policy → S, S_3d and the per-candidate metrics.

One jitted program (vmap over episodes, `lax.scan` over steps, like shared/envs/rollout.py) serves
both policy modes: whether the policy samples (stochastic, as the published code evaluated) or
takes the distribution's mode (deterministic) is a traced flag, so a candidate compiles its
evaluator once and reuses it for the training curve, the stochastic and the deterministic run.
Every step's scalar `state.metrics` are summed over the counted steps of each episode: steps
t = 1..T where T is the termination step (which counts) or the episode length. The first
episode's qpos at every step comes back too, for the rollout artifact. docs/evaluation.md states
the protocol and every metric's definition.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jp
import numpy as np

from shared.envs.codesign_env import REWARD_COMPONENT_PREFIX, SCORE_2D, SCORE_3D

NONFINITE_KEY = REWARD_COMPONENT_PREFIX + "nonfinite"
# Below this mean net displacement (m) energy per metre is undefined (reported as null).
MIN_DISPLACEMENT_FOR_EFFICIENCY = 0.01

# Seed derivation (documented in docs/evaluation.md): base key PRNGKey(seed), folded with a purpose.
KEY_CURVE = 1
KEY_STOCHASTIC = 2
KEY_DETERMINISTIC = 3

MakePolicy = Callable[..., Callable]  # brax's make_policy(params, deterministic) -> policy(obs, key)


@dataclass(frozen=True)
class EpisodeBatch:
    """Host-side (numpy, float64) per-episode totals of one evaluation run."""

    sums: dict[str, np.ndarray]  # metric name (and "reward") -> (n,) sum over counted steps
    length: np.ndarray  # (n,) counted steps
    fell: np.ndarray  # (n,) 1.0 where the episode terminated early
    start_xy: np.ndarray  # (n, 2) torso position after reset
    end_xy: np.ndarray  # (n, 2) torso position after the last counted step
    first_qpos: np.ndarray  # (T + 1, nq) qpos of episode 0: the reset state, then after every policy step
    first_counted: np.ndarray  # (T + 1,) whether that state is inside episode 0 (counted)
    deterministic: bool
    max_steps: int

    @property
    def episodes(self) -> int:
        return int(self.length.shape[0])


def evaluation_key(seed: int, purpose: int, index: int = 0) -> jax.Array:
    return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), purpose), index)


class PolicyEvaluator:
    """Compiled evaluation of one environment and network (brax's `make_policy`) over `episodes` episodes."""

    def __init__(self, env, make_policy: MakePolicy, episodes: int, episode_length: int, action_repeat: int = 1):
        if episode_length % action_repeat:
            raise ValueError(f"episode_length = {episode_length} must be a multiple of action_repeat = {action_repeat}")
        self.env = env
        self.episodes = episodes
        self.episode_length = episode_length
        self.action_repeat = action_repeat
        self.policy_steps = episode_length // action_repeat
        self._run = jax.jit(self.build(make_policy))

    def build(self, make_policy: MakePolicy):
        """The protocol's pure `run(params, key, deterministic) -> (sums, length, fell, start_xy, end_xy, qpos,
        counted)`, uncompiled: this evaluator jits it, the batched trainers trace it inside their programs."""
        env, repeat, steps = self.env, self.action_repeat, self.policy_steps

        def episode(params, key, deterministic):
            reset_key, key = jax.random.split(key)
            state = env.reset(reset_key)
            keys = sorted(k for k, v in state.metrics.items() if jp.ndim(v) == 0)
            sample = make_policy(params, deterministic=False)
            mode = make_policy(params, deterministic=True)
            start_xy = state.pipeline_state.x.pos[0, :2]

            def body(carry, _):
                state, key, active, sums, length, last_xy, fell = carry
                key, act_key = jax.random.split(key)
                counted = active
                action = jp.where(deterministic, mode(state.obs, act_key)[0], sample(state.obs, act_key)[0])
                for _ in range(repeat):  # physics steps per policy step; every one is scored
                    state = env.step(state, action)
                    values = {**{k: state.metrics[k] for k in keys}, "reward": state.reward}
                    sums = {k: sums[k] + active * values[k] for k in sums}
                    length = length + active
                    last_xy = jp.where(active > 0, state.pipeline_state.x.pos[0, :2], last_xy)
                    fell = jp.maximum(fell, active * state.done)
                    active = active * (1.0 - state.done)
                return (state, key, active, sums, length, last_xy, fell), (state.pipeline_state.q, counted)

            sums0 = {k: jp.zeros(()) for k in [*keys, "reward"]}
            init = (state, key, jp.ones(()), sums0, jp.zeros(()), start_xy, jp.zeros(()))
            (_, _, _, sums, length, end_xy, fell), (qs, counted) = jax.lax.scan(body, init, None, length=steps)
            qpos = jp.concatenate([state.pipeline_state.q[None], qs])
            counted = jp.concatenate([jp.ones((1,)), counted])
            return sums, length, fell, start_xy, end_xy, qpos, counted

        def run(params, key, deterministic):
            keys = jax.random.split(key, self.episodes)
            sums, length, fell, start_xy, end_xy, qpos, counted = jax.vmap(
                episode, in_axes=(None, 0, None))(params, keys, deterministic)
            return sums, length, fell, start_xy, end_xy, qpos[0], counted[0]

        return run

    def run(self, params, key: jax.Array, deterministic: bool) -> EpisodeBatch:
        out = self._run(params, key, jp.asarray(deterministic))
        sums, length, fell, start_xy, end_xy, qpos, counted = jax.device_get(out)
        f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
        return EpisodeBatch(sums={k: f64(v) for k, v in sums.items()}, length=f64(length), fell=f64(fell),
                            start_xy=f64(start_xy), end_xy=f64(end_xy), first_qpos=np.asarray(qpos, np.float32),
                            first_counted=np.asarray(counted) > 0, deterministic=bool(deterministic),
                            max_steps=self.episode_length)


def summarize(batch: EpisodeBatch):
    """The EvaluationSummary of a batch: means over episodes (docs/evaluation.md)."""
    from services.trainer_worker.result import EvaluationSummary

    length = np.maximum(batch.length, 1.0)
    s, s3 = batch.sums[SCORE_2D], batch.sums[SCORE_3D]
    displacement = np.linalg.norm(batch.end_xy - batch.start_xy, axis=1)
    energy = batch.sums["control_energy"]
    mean_displacement = float(displacement.mean())
    components = {k[len(REWARD_COMPONENT_PREFIX):]: float(v.mean()) for k, v in sorted(batch.sums.items())
                  if k.startswith(REWARD_COMPONENT_PREFIX) and k != NONFINITE_KEY}
    return EvaluationSummary(
        deterministic=batch.deterministic,
        episodes=batch.episodes,
        max_steps=batch.max_steps,
        s=float(s.mean()), s_std=float(s.std()),
        s_3d=float(s3.mean()), s_3d_std=float(s3.std()),
        episode_return=float(batch.sums["reward"].mean()), episode_return_std=float(batch.sums["reward"].std()),
        episode_length=float(batch.length.mean()),
        fall_rate=float(batch.fell.mean()),
        forward_velocity=float((batch.sums["forward_velocity"] / length).mean()),
        control_energy=float(energy.mean()),
        displacement=mean_displacement,
        forward_displacement=float((batch.end_xy[:, 0] - batch.start_xy[:, 0]).mean()),
        energy_per_metre=(float(energy.mean()) / mean_displacement
                          if mean_displacement >= MIN_DISPLACEMENT_FOR_EFFICIENCY else None),
        uprightness=float((batch.sums["uprightness"] / length).mean()),
        reward_components=components,
        nonfinite_reward_steps=float(batch.sums.get(NONFINITE_KEY, np.zeros(1)).mean()),
    )
