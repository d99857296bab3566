"""Every evaluation run of one candidate inside the batched trainers' traced programs (PPO and SAC alike).

The protocol is services/trainer_worker/evaluation.py's (docs/evaluation.md), with
`PolicyEvaluator`'s own episode program traced rather than separately compiled. The trainers take
parameter snapshots where the reference trainer evaluates (before training and after every epoch)
and run all evaluations after training: the curve points (stochastic, keys KEY_CURVE/i), then the
final stochastic and deterministic runs (keys KEY_STOCHASTIC, KEY_DETERMINISTIC), as one `vmap`
or, with `eval_batch`, a `lax.map` over the runs (`eval_batch` = 1: one run at a time).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jp

from services.trainer_worker import evaluation
from shared.envs.codesign_env import CoDesignEnv


class EvaluationRuns(NamedTuple):
    """Evaluation episodes (evaluation.PolicyEvaluator's outputs), one leading entry per run."""

    sums: dict[str, jax.Array]  # (runs, episodes) per metric
    length: jax.Array
    fell: jax.Array
    start_xy: jax.Array
    end_xy: jax.Array
    first_qpos: jax.Array  # (runs, T + 1, nq)
    first_counted: jax.Array  # (runs, T + 1)


def evaluation_program(env: CoDesignEnv, make_policy, hp):
    """`run(params, key, deterministic)` of the evaluation protocol as a pure function to trace inside a
    trainer: PolicyEvaluator's own program, uncompiled."""
    evaluator = evaluation.PolicyEvaluator(env, make_policy, hp.eval_episodes, hp.episode_length, hp.action_repeat)
    return evaluator.build(make_policy)


def evaluation_runs(env: CoDesignEnv, make_policy, hp, seed: jax.Array, first, snapshots,
                    eval_batch: int | None = None) -> EvaluationRuns:
    """The curve (`first`: the inference parameters before training; `snapshots`: after each epoch, stacked)
    and the final stochastic and deterministic runs from the last snapshot. Inference parameters are
    (normaliser state, policy parameters), what brax's make_policy reads."""
    points = 1 + int(jax.tree_util.tree_leaves(snapshots)[0].shape[0])
    final = jax.tree_util.tree_map(lambda x: x[-1], snapshots)
    params = jax.tree_util.tree_map(lambda a, s, f: jp.concatenate([a[None], s, f[None], f[None]]),
                                    first, snapshots, final)
    keys = [evaluation.evaluation_key(seed, evaluation.KEY_CURVE, i) for i in range(points)]
    keys += [evaluation.evaluation_key(seed, evaluation.KEY_STOCHASTIC),
             evaluation.evaluation_key(seed, evaluation.KEY_DETERMINISTIC)]
    deterministic = jp.array([False] * (points + 1) + [True])
    run = evaluation_program(env, make_policy, hp)

    def one(args):
        p, k, det = args
        return run(p, k, det)

    xs = (params, jp.stack(keys), deterministic)
    # All runs in parallel by default (one batch of runs × episodes worlds); eval_batch bounds memory.
    if eval_batch is None:
        out = jax.vmap(one)(xs)
    elif eval_batch == 1:
        # One run after another, without a size-1 vmap: the episodes then have the training envs' batch
        # shape when eval_episodes == num_envs, and XLA deduplicates the physics (a third less compile
        # time on a CPU, where compilation dominates).
        out = jax.lax.map(one, xs)
    else:
        out = jax.lax.map(one, xs, batch_size=eval_batch)
    sums, length, fell, start_xy, end_xy, qpos, counted = out
    return EvaluationRuns(sums=sums, length=length, fell=fell, start_xy=start_xy, end_xy=end_xy,
                          first_qpos=qpos, first_counted=counted)
