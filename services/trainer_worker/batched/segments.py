"""Training in segments: the batched programs run epoch by epoch from Python, with the whole training
state checkpointed between epochs (docs/batched-training.md, "Segments").

A segment is one epoch, i.e. one evaluation interval: the training state at its end is what brax's
trainers hold when they evaluate. Three programs per (task, budget, width, reward table), each
compiled once and reused by every segment and every round:

- `start(inputs) -> (state, first)`: initialisation (SAC: and the replay prefill), and the step-0
  curve point's inference parameters;
- `segment(inputs, state) -> (state, (snapshot, losses))`: one epoch;
- `evaluate(inputs, params, point, kind) -> one evaluation run`: a curve point (kind 0), the final
  stochastic (1) or deterministic (2) run, with the keys the one-shot program uses.

This module holds the pieces the PPO and SAC programs share (the evaluation run) and the
checkpoint format; the runner (runner.py::train_segmented) drives them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jp
import numpy as np

from services.trainer_worker import evaluation

KIND_CURVE, KIND_STOCHASTIC, KIND_DETERMINISTIC = 0, 1, 2

CHECKPOINT_DIR = "checkpoints"
CHECKPOINT_FORMAT = 1
KEEP_CHECKPOINTS = 2  # the last two segments: after a crash mid-writing, a chunk's candidates differ by <= 1


def epoch_loop(epoch, carry, first_epoch: jax.Array, epochs: jax.Array, total_epochs: int):
    """`epochs` (traced) calls of `epoch(carry, None) -> (carry, out)` from `carry`, as one while loop, with the
    outputs written to row first_epoch + i of fixed (total_epochs, ...) buffers (zeros elsewhere).

    The trip count is a runtime input, so one executable runs any number of epochs: K calls of one epoch
    and one call of K epochs execute the same loop body on the same values, bit for bit (XLA cannot
    unroll or specialise a loop whose length it does not know)."""
    shapes = jax.eval_shape(lambda c: epoch(c, None)[1], carry)
    buffers = jax.tree_util.tree_map(lambda s: jp.zeros((total_epochs, *s.shape), s.dtype), shapes)

    def body(i, value):
        carry, buffers = value
        carry, out = epoch(carry, None)
        buffers = jax.tree_util.tree_map(
            lambda b, o: jax.lax.dynamic_update_index_in_dim(b, o, first_epoch + i, 0), buffers, out)
        return carry, buffers

    return jax.lax.fori_loop(0, epochs, body, (carry, buffers))


def evaluation_run(env, make_policy, hp, seed: jax.Array, params, point: jax.Array, kind: jax.Array):
    """One run of the evaluation protocol (evaluate.evaluation_program) as the one-shot programs do it in
    evaluate.evaluation_runs: curve point `point` with key KEY_CURVE/point (stochastic), or the final
    stochastic (KEY_STOCHASTIC) or deterministic (KEY_DETERMINISTIC) run. `point` and `kind` are traced,
    so one compiled program serves every point."""
    from services.trainer_worker.batched.evaluate import evaluation_program

    keys = jp.stack([evaluation.evaluation_key(seed, evaluation.KEY_CURVE, point),
                     evaluation.evaluation_key(seed, evaluation.KEY_STOCHASTIC),
                     evaluation.evaluation_key(seed, evaluation.KEY_DETERMINISTIC)])
    run = evaluation_program(env, make_policy, hp)
    return run(params, keys[kind], kind == KIND_DETERMINISTIC)


# ---- checkpoints -------------------------------------------------------------------------------------------
def checkpoint_dir(artifact_dir: str | os.PathLike) -> Path:
    return Path(artifact_dir) / CHECKPOINT_DIR


def checkpoint_path(artifact_dir: str | os.PathLike, segment: int) -> Path:
    return checkpoint_dir(artifact_dir) / f"segment_{segment:04d}.msgpack"


def write_checkpoint(artifact_dir: str | os.PathLike, segment: int, fingerprint: str, tree: Any) -> Path:
    """The candidate's whole carried state after `segment` segments (any pytree of arrays), as msgpack
    (flax.serialization), written atomically; older checkpoints beyond the last KEEP_CHECKPOINTS go."""
    from flax import serialization

    from services.trainer_worker import artifacts

    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]
    payload = {"format": CHECKPOINT_FORMAT, "segment": segment, "fingerprint": fingerprint,
               "leaves": {str(i): leaf for i, leaf in enumerate(leaves)}}
    path = checkpoint_path(artifact_dir, segment)
    path.parent.mkdir(parents=True, exist_ok=True)
    artifacts.atomic_write_bytes(path, serialization.msgpack_serialize(payload))
    for old in saved_segments(artifact_dir)[:-KEEP_CHECKPOINTS]:
        checkpoint_path(artifact_dir, old).unlink(missing_ok=True)
    return path


def saved_segments(artifact_dir: str | os.PathLike) -> list[int]:
    """Segments with a checkpoint in the candidate's folder, in order."""
    folder = checkpoint_dir(artifact_dir)
    if not folder.is_dir():
        return []
    found = []
    for p in folder.glob("segment_*.msgpack"):
        try:
            found.append(int(p.stem.split("_", 1)[1]))
        except ValueError:
            continue
    return sorted(found)


def read_checkpoint(artifact_dir: str | os.PathLike, segment: int, fingerprint: str, like: Any) -> Any | None:
    """The checkpoint of `segment` as a pytree shaped like `like` (arrays or ShapeDtypeStructs), or None when
    it is missing, unreadable, of another job (fingerprint) or of another shape (a different program)."""
    from flax import serialization

    path = checkpoint_path(artifact_dir, segment)
    try:
        payload = serialization.msgpack_restore(path.read_bytes())
    except (OSError, ValueError, TypeError, KeyError):
        return None
    if (not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT
            or payload.get("fingerprint") != fingerprint or payload.get("segment") != segment):
        return None
    template, treedef = jax.tree_util.tree_flatten(like)
    stored = payload.get("leaves") or {}
    if len(stored) != len(template):
        return None
    leaves = []
    for i, want in enumerate(template):
        got = np.asarray(stored.get(str(i)))
        if got.shape != tuple(want.shape) or got.dtype != np.dtype(want.dtype):
            return None
        leaves.append(got)
    return jax.tree_util.tree_unflatten(treedef, leaves)


REWARD_TABLE = "reward_table.json"


def write_reward_table(artifact_dir: str | os.PathLike, sources: list[str]) -> None:
    """The reward programs of the program that trains the candidate, in table order: a later call that continues
    it (a halving rung's survivors, fewer of them) rebuilds the very program instead of a smaller one."""
    from services.trainer_worker import artifacts

    artifacts.atomic_write_json(checkpoint_dir(artifact_dir) / REWARD_TABLE, sources)


def read_reward_table(artifact_dir: str | os.PathLike) -> list[str] | None:
    import json

    try:
        value = json.loads((checkpoint_dir(artifact_dir) / REWARD_TABLE).read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, list) and all(isinstance(v, str) for v in value) else None


def clear_checkpoints(artifact_dir: str | os.PathLike) -> None:
    for segment in saved_segments(artifact_dir):
        checkpoint_path(artifact_dir, segment).unlink(missing_ok=True)
