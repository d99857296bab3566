"""A chunk of candidates trained segment by segment, checkpointed after every segment, resumable.

The counterpart of runner.train_chunk for `run_batch(..., segmented=True)` (docs/batched-training.md,
"Segments"): the same inputs, results and artifacts, from three compiled programs (segments.py)
instead of one, with the training state carried between segments through the host:

1. `start` (initialisation; SAC: the replay prefill), then curve point 0;
2. for every epoch: `segment` (one epoch), curve point i (an evaluation run), a checkpoint per
   candidate (`checkpoints/segment_NNNN.msgpack`: the whole state, curve points and losses so far),
   a `training` progress event carrying the point (steps, evaluation reward, S);
3. the final stochastic and deterministic runs, then the artifacts as train_chunk writes them.

A chunk whose candidates all hold a checkpoint of segment s (of this job: fingerprint) continues
from s, never from zero; the results equal an uninterrupted run's bit for bit (the same programs
on the same values). `stop_at_epoch` trains only that far (successive halving's rungs): the
candidates' partial results are returned (not written as result.json) and their checkpoints stay,
so a later call continues them.

Memory: each segment's state travels to the host (device_get) for its checkpoint, SAC's replay
buffers included (11 MB per walker2d candidate at the paper's budget).
"""

from __future__ import annotations

import hashlib
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jp
import numpy as np

from services.trainer_worker import evaluation, training
from services.trainer_worker.batched import segments
from services.trainer_worker.batched.candidate_env import template_env
from services.trainer_worker.batched.compile_count import CompileCounter
from services.trainer_worker.batched.evaluate import EvaluationRuns
from services.trainer_worker.batched.results import (
    BatchTiming,
    PreparedJob,
    env_steps,
    episode_batch,
    write_inputs,
    write_result,
)
from services.trainer_worker.batched.reward_dispatch import RewardTable
from services.trainer_worker.batched.runner import (
    ProgramKey,
    batch_inputs,
    divergence,
    fingerprint,
    make_program,
    program_key,
)
from services.trainer_worker.hyperparams import Hyperparams
from services.trainer_worker.pool_result import PartialTraining
from services.trainer_worker.result import CandidateResult
from shared.envs.codesign_env import SCORE_2D
from shared.physics import DEFAULT_PHYSICS

# The jitted functions' names, as compile events report them (compile_count.CompileCounter).
SEGMENT_PROGRAM_NAMES = {
    "ppo": ("batched_ppo_start", "batched_ppo_segment", "batched_ppo_evaluate"),
    "sac": ("batched_sac_start", "batched_sac_segment", "batched_sac_evaluate"),
}


@dataclass
class SegmentPrograms:
    key: ProgramKey
    program: Any  # PPOProgram | SACProgram
    start: Any
    segment: Any
    evaluate: Any
    state_shape: Any  # (state, first) of width candidates, as ShapeDtypeStructs
    run_shape: Any  # one candidate's evaluation run
    loss_shape: Any  # one candidate's per-epoch loss means
    compile_s: float
    fingerprint: str


_SEGMENT_PROGRAMS: dict[ProgramKey, SegmentPrograms] = {}


def clear_segment_program_cache() -> None:
    _SEGMENT_PROGRAMS.clear()


def segment_programs(task_name: str, hp: Hyperparams, table: RewardTable, inputs,
                     eval_batch: int | None = None, physics: str = DEFAULT_PHYSICS) -> tuple[SegmentPrograms, float]:
    """The three executables for `inputs`' width, and the seconds this call spent compiling them."""
    key = program_key(task_name, hp, table, inputs, eval_batch, physics)
    if key in _SEGMENT_PROGRAMS:
        return _SEGMENT_PROGRAMS[key], 0.0
    begun = time.perf_counter()
    jax.clear_caches()  # lowered cold, the modules are the same in every process (runner.lower_program)
    program = make_program(task_name, hp, table, eval_batch, physics)
    start_name, segment_name, evaluate_name = SEGMENT_PROGRAM_NAMES[hp.algorithm]

    def start(inputs):
        return jax.vmap(program.start)(inputs)

    def segment(inputs, state, epochs):
        return jax.vmap(program.segment, in_axes=(0, 0, None))(inputs, state, epochs)

    def evaluate(inputs, params, point, kind):
        return jax.vmap(program.evaluate, in_axes=(0, 0, None, None))(inputs, params, point, kind)

    start.__name__, segment.__name__, evaluate.__name__ = start_name, segment_name, evaluate_name
    state_shape = jax.eval_shape(start, inputs)
    scalar = jax.ShapeDtypeStruct((), jp.int32)  # segment's epoch count and evaluate's point and kind
    lowered = [jax.jit(start).lower(inputs), jax.jit(segment).lower(inputs, state_shape[0], scalar),
               jax.jit(evaluate).lower(inputs, state_shape[1], scalar, scalar)]
    executables = [lo.compile() for lo in lowered]
    unbatched = lambda tree: jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), tree)  # noqa: E731
    # segment's outputs: (state, (snapshots, losses)), the latter two (width, epochs, ...) buffers.
    loss_shape = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape[2:], x.dtype), lowered[1].out_info[1][1])
    compile_s = time.perf_counter() - begun
    combined = hashlib.sha256("".join(fingerprint(lo) for lo in lowered).encode()).hexdigest()
    _SEGMENT_PROGRAMS[key] = SegmentPrograms(key=key, program=program, start=executables[0], segment=executables[1],
                                             evaluate=executables[2], state_shape=state_shape,
                                             run_shape=unbatched(lowered[2].out_info), loss_shape=loss_shape,
                                             compile_s=compile_s,
                                             fingerprint=combined)
    return _SEGMENT_PROGRAMS[key], compile_s


def _slice(tree, i: int):
    return jax.tree_util.tree_map(lambda x: np.asarray(x[i]), tree)


def _stack(trees: Sequence[Any]):
    return jax.tree_util.tree_map(lambda *xs: jp.asarray(np.stack(xs)), *trees)


@dataclass
class Carried:
    """One candidate's carried state between segments (what its checkpoint holds)."""

    state: Any
    curve: list[Any]  # evaluation runs of curve points 0..epoch (one run's outputs each)
    losses: list[Any]  # per-epoch loss means


def _tree_of(c: Carried):
    return {"state": c.state, "curve": list(c.curve), "losses": list(c.losses)}


def _resume_point(chunk: Sequence[PreparedJob], like_of, target: int) -> tuple[int, list[Carried] | None]:
    """The latest segment s <= target every candidate of the chunk holds a readable checkpoint of."""
    common = set.intersection(*(set(segments.saved_segments(p.job.artifact_dir)) for p in chunk))
    for s in sorted((s for s in common if 1 <= s <= target), reverse=True):
        like = like_of(s)
        loaded = [segments.read_checkpoint(p.job.artifact_dir, s, p.fingerprint, like) for p in chunk]
        if all(t is not None for t in loaded):
            return s, [Carried(state=t["state"], curve=list(t["curve"]), losses=list(t["losses"])) for t in loaded]
    return 0, None


def _emit(progress, p: PreparedJob, phase: str, steps: int, started: float, point=None) -> None:
    if progress is not None:
        extra = {} if point is None else {"eval_reward": point[0], "s": point[1]}
        progress(training.ProgressEvent(candidate_id=p.job.candidate_id, phase=phase, steps=steps,
                                        total_steps=p.hp.expected_env_steps(), elapsed_s=time.perf_counter() - started,
                                        **extra))


def _point(run) -> tuple[float, float]:
    """(evaluation reward, S) of one curve run, averaged in float64 as results.write_result averages them."""
    sums = run[0]
    return (float(np.asarray(sums["reward"], np.float64).mean()),
            float(np.asarray(sums[SCORE_2D], np.float64).mean()))


def _evaluation_runs(runs: Sequence[Any]) -> EvaluationRuns:
    sums, length, fell, start_xy, end_xy, qpos, counted = (
        jax.tree_util.tree_map(lambda *xs: np.stack(xs), *[r[j] for r in runs]) for j in range(7))
    return EvaluationRuns(sums=sums, length=length, fell=fell, start_xy=start_xy, end_xy=end_xy,
                          first_qpos=qpos, first_counted=counted)


def train_chunk_segmented(chunk: Sequence[PreparedJob], table: RewardTable, width: int,
                          eval_batch: int | None = None, progress: training.ProgressFn | None = None,
                          started: float | None = None, *, stop_at_steps: int | None = None,
                          after_segment=None, epochs_per_call: int = 1):
    """runner.train_chunk in segments (module docstring). Returns (results in chunk order: CandidateResult,
    PartialTraining when stopped at `stop_at_steps` (rounded up to the next evaluation boundary) short of the
    budget, None where diverged;
    {candidate_id: why diverged}; the call's timing). `after_segment(epoch)` is called after each
    segment's checkpoints are written (tests use it to simulate a crash). `epochs_per_call`: epochs per
    call of the segment program (1: a checkpoint and a curve point after every epoch; the budget's epoch
    count: the whole training in one call, the one-shot reference of tests/batched/test_segments.py —
    the same executable either way, so the same results bit for bit)."""
    started = time.perf_counter() if started is None else started
    chunk = list(chunk)
    task, hp = chunk[0].task, chunk[0].hp
    inputs = batch_inputs(chunk, table, width)
    for p in chunk:
        write_inputs(p)
        segments.write_reward_table(p.job.artifact_dir, [slot.source for slot in table.slots])
        _emit(progress, p, "compiling", 0, started)
    start_names = SEGMENT_PROGRAM_NAMES[hp.algorithm]
    with CompileCounter() as counter:
        programs, compile_s = segment_programs(task.name, hp, table, inputs, eval_batch, chunk[0].job.physics)
        program = programs.program
        epochs = program.epochs
        curve_steps = program.curve_steps()
        target = stop_epoch(curve_steps, stop_at_steps)
        pad = width - len(chunk)
        run_s = 0.0

        def run(fn, *args):
            nonlocal run_s
            begun = time.perf_counter()
            out = jax.device_get(jax.block_until_ready(fn(*args)))
            run_s += time.perf_counter() - begun
            return out

        def evaluate(params, point: int, kind: int):
            return run(programs.evaluate, inputs, params, jp.int32(point), jp.int32(kind))

        one_state = jax.tree_util.tree_map(lambda s: jax.ShapeDtypeStruct(s.shape[1:], s.dtype), programs.state_shape[0])
        run_shape, loss_shape = programs.run_shape, programs.loss_shape

        def like_of(s: int):
            return {"state": one_state, "curve": [run_shape] * (s + 1), "losses": [loss_shape] * s}

        done, carried = _resume_point(chunk, like_of, target)
        for p in chunk:
            _emit(progress, p, "training", curve_steps[done] if done else 0, started)
        if carried is None:
            state, first = run(programs.start, inputs)
            point0 = evaluate(first, 0, segments.KIND_CURVE)
            carried = [Carried(state=_slice(state, i), curve=[_slice(point0, i)], losses=[]) for i in range(len(chunk))]
        state = _stack([c.state for c in carried] + [carried[0].state] * pad)
        epoch = done
        while epoch < target:
            n = min(epochs_per_call, target - epoch)
            state, (snapshots, losses) = run(programs.segment, inputs, state, jp.int32(n))
            for e in range(epoch, epoch + n):
                point = evaluate(jax.tree_util.tree_map(lambda x, e=e: x[:, e], snapshots), e + 1, segments.KIND_CURVE)
                for i, p in enumerate(chunk):
                    c = carried[i]
                    c.curve = [*c.curve, _slice(point, i)]
                    c.losses = [*c.losses, jax.tree_util.tree_map(lambda x, e=e: x[e], _slice(losses, i))]
                    _emit(progress, p, "training", curve_steps[e + 1], started, _point(c.curve[-1]))
            epoch += n
            for i, p in enumerate(chunk):
                carried[i].state = _slice(state, i)
                segments.write_checkpoint(p.job.artifact_dir, epoch, p.fingerprint, _tree_of(carried[i]))
            if after_segment is not None:
                after_segment(epoch)
            state = jax.tree_util.tree_map(jp.asarray, state)
        params = program.inference_params(jax.tree_util.tree_map(jp.asarray, state))
        stochastic = evaluate(params, 0, segments.KIND_STOCHASTIC)
        deterministic = evaluate(params, 0, segments.KIND_DETERMINISTIC)
        ended = time.perf_counter()
    names = start_names
    timing = BatchTiming(started=started, compile_s=compile_s, run_s=run_s, width=width, candidates=len(chunk),
                         fingerprint=programs.fingerprint, algorithm=hp.algorithm, ended=ended,
                         env_steps=sum(env_steps(_counter(program, c.state)) for c in carried),
                         compiles=sum(counter.compiles(n) for n in names),
                         cache_loads=sum(counter.cache_loads(n) for n in names), call_id=uuid.uuid4().hex)
    results: list[Any] = []
    diverged: dict[str, str] = {}
    for i, p in enumerate(chunk):
        c = carried[i]
        evaluations = _evaluation_runs([*c.curve, _slice(stochastic, i), _slice(deterministic, i)])
        losses = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *c.losses) if c.losses else {}
        out = program.outputs(c.state, evaluations, losses)
        why = divergence(out)
        if why is not None:
            diverged[p.job.candidate_id] = why
            results.append(None)
            continue
        if target < epochs:
            summary = evaluation.summarize(episode_batch(evaluations, len(c.curve), False, hp.episode_length))
            curve = [{"steps": curve_steps[j], "eval_reward": _point(r)[0], "s": _point(r)[1]}
                     for j, r in enumerate(c.curve)]
            results.append(PartialTraining(epoch=target, env_steps=env_steps(_counter(program, c.state)),
                                           s=summary.s, s_3d=summary.s_3d, curve=curve))
            continue
        _emit(progress, p, "writing", hp.expected_env_steps(), started)
        result = write_result(p, out, curve_steps=curve_steps[:len(c.curve)],
                              reward_keys=table.keys_of(table.index(p.reward.sha256)),
                              template_env=template_env(task.name, p.job.physics), timing=timing)
        segments.clear_checkpoints(p.job.artifact_dir)  # result.json is the candidate's state from now on
        _emit(progress, p, "done", result.steps.actual, started)
        results.append(result)
    return results, diverged, timing


def stop_epoch(curve_steps: Sequence[int], stop_at_steps: int | None) -> int:
    """Epochs to train for a step target: the first evaluation boundary at or past it (all epochs for None)."""
    epochs = len(curve_steps) - 1
    if stop_at_steps is None:
        return epochs
    return next((e for e in range(1, epochs + 1) if curve_steps[e] >= stop_at_steps), epochs)


def _counter(program, state):
    return state.ts["env_steps"] if isinstance(state.ts, dict) else state.ts.env_steps


__all__ = ["CandidateResult", "PartialTraining", "SegmentPrograms", "segment_programs", "train_chunk_segmented"]
