"""train_batch(jobs) -> list[CandidateResult]: train same-task candidates together in one compiled program.

The trainer-pool entry point beside `train_candidate` (services/trainer_worker/training.py), with
the same inputs (TrainingJob), outputs (CandidateResult) and artifact layout. Order of work:

1. check every job (task, budget, design, reward, and that the design's compiled model has the
   task's structure); any refusal raises BatchRejected before anything is trained or written;
2. return completed results of jobs already done (`resume`), group the rest by (task, budget);
3. each group (PPO: ppo.py; SAC: sac.py) trains in chunks of `width` candidates, padded to `width`
   with copies of the chunk's first candidate (their outputs are discarded): one compiled program
   per (task, budget, width, reward table), cached in this process and in JAX's persistent
   compilation cache; a SAC program whose replay buffers (one per candidate) would exceed the
   replay memory limit is refused before anything trains;
4. each candidate's artifacts are written as train_candidate writes them, result.json last.

What is traced (may change without recompiling) and what is compiled in: docs/batched-training.md.
"""

from __future__ import annotations

import hashlib
import os
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import shared.quiet_imports  # noqa: F401  (must run before brax and mujoco.mjx are imported)

# isort: split
import jax
import jax.numpy as jp
import numpy as np

from services.trainer_worker import artifacts, brax_compat, training
from services.trainer_worker.batched.candidate_env import template_env
from services.trainer_worker.batched.compile_count import CompileCounter
from services.trainer_worker.batched.ppo import CandidateInputs, PPOOutputs, PPOProgram
from services.trainer_worker.batched.results import (
    BatchTiming,
    PreparedJob,
    env_steps,
    write_inputs,
    write_result,
)
from services.trainer_worker.batched.reward_dispatch import RewardTable, component_keys, slot_of
from services.trainer_worker.batched.sac import SACOutputs, SACProgram, replay_buffer_bytes
from services.trainer_worker.batched.stacking import (
    StructureMismatch,
    common_structure,
    initial_pose,
    load_system,
    stack_systems,
    take,
)
from services.trainer_worker.errors import CandidateRejected
from services.trainer_worker.hyperparams import Hyperparams, SACHyperparams
from services.trainer_worker.job import TrainingJob
from services.trainer_worker.result import CandidateResult
from services.trainer_worker.reward_loading import LoadedReward, load_reward
from shared.physics import DEFAULT_PHYSICS
from shared.tasks import get_task

# The jitted functions' names, as compile events report them (compile_count.CompileCounter).
PROGRAM_NAME = "batched_ppo_train"
SAC_PROGRAM_NAME = "batched_sac_train"
PROGRAM_NAMES = {"ppo": PROGRAM_NAME, "sac": SAC_PROGRAM_NAME}

# Replay memory a SAC program may hold (width × one candidate's buffer), unless the caller or
# $D2C_REPLAY_LIMIT_BYTES says otherwise. The paper's budgets need 5.6 MB (hopper) and 11.3 MB
# (walker2d) per candidate, 180 MB for 16 walkers; the limit catches overrides such as a
# max_replay_size of millions before they fail inside XLA's allocator.
DEFAULT_REPLAY_LIMIT_BYTES = 4 * 2**30
REPLAY_LIMIT_ENV = "D2C_REPLAY_LIMIT_BYTES"

Outputs = PPOOutputs | SACOutputs


class BatchRejected(ValueError):
    """Some jobs of a batch are unusable; nothing was trained or written. Resubmit `accepted` alone."""

    def __init__(self, rejected: dict[str, CandidateRejected], accepted: list[TrainingJob]):
        self.rejected = rejected
        self.accepted = accepted
        details = "; ".join(f"{cid}: {exc.part}: {exc.message}" for cid, exc in rejected.items())
        super().__init__(f"{len(rejected)} of {len(rejected) + len(accepted)} jobs rejected, nothing trained: "
                         f"{details}")


class TrainingDiverged(RuntimeError):
    """Some candidates trained to non-finite parameters or scores (brax's ppo.train fails the same
    candidates with an AssertionError); every other candidate was trained and written.

    `diverged`: candidate_id -> what was non-finite; `results`: in job order, None where diverged;
    `calls`: the program calls' timings (the round's cost is known even when a candidate diverged).
    Deterministic for a given job: retrying it gives the same divergence.
    """

    def __init__(self, diverged: dict[str, str], results: list[CandidateResult | None],
                 calls: list[BatchTiming] | None = None):
        self.diverged = diverged
        self.results = results
        self.calls = list(calls or [])
        details = "; ".join(f"{cid}: {why}" for cid, why in diverged.items())
        super().__init__(f"{len(diverged)} of {len(results)} candidates diverged (nothing written for them): "
                         f"{details}")


# ---- checking ---------------------------------------------------------------------------------------
def prepare_job(job: TrainingJob) -> PreparedJob:
    """The checked inputs of one job, or CandidateRejected naming what is wrong."""
    task, hp, xml, reward = training.prepare_inputs(job)
    component_keys(task, reward.fn)  # the reward traces with the task's shapes (else CandidateRejected)
    try:
        common_structure([load_system(xml)], template_env(task.name, job.physics).sys)
    except StructureMismatch as exc:
        raise CandidateRejected("design", str(exc).replace("design 0", "the design", 1)) from None
    return PreparedJob(job=job, task=task, hp=hp, xml=xml, reward=reward, fingerprint=job.fingerprint())


def check_batch(jobs: Sequence[TrainingJob], *, width: int | None = None,
                replay_limit_bytes: int | None = None) -> tuple[list[PreparedJob], dict[str, CandidateRejected]]:
    """(prepared jobs, {candidate_id: why rejected}) without training anything.

    Besides each job's own checks, the jobs of a SAC group are rejected ("hyperparameters") when
    the replay buffers of one program (`width`, default the group's size, × one candidate's buffer)
    exceed `replay_limit_bytes` (default $D2C_REPLAY_LIMIT_BYTES or DEFAULT_REPLAY_LIMIT_BYTES).
    """
    _check_unique(jobs)
    prepared, rejected = [], {}
    for job in jobs:
        try:
            prepared.append(prepare_job(job))
        except CandidateRejected as exc:
            rejected[job.candidate_id] = exc
    limit = replay_limit(replay_limit_bytes)
    for (task_name, _, hp), group in groups_of(prepared).items():
        why = replay_memory_refusal(task_name, hp, width or len(group), limit)
        if why is not None:
            rejected.update({p.job.candidate_id: CandidateRejected("hyperparameters", why) for p in group})
    prepared = [p for p in prepared if p.job.candidate_id not in rejected]
    return prepared, rejected


def groups_of(prepared: Sequence[PreparedJob]) -> dict[tuple[str, str, Any], list[PreparedJob]]:
    """Jobs that can share a program: same task, same physics profile, same resolved hyperparameters
    (in job order); keyed (task, physics, hyperparameters)."""
    groups: dict[tuple[str, str, Any], list[PreparedJob]] = {}
    for p in prepared:
        groups.setdefault((p.task.name, p.job.physics, p.hp), []).append(p)
    return groups


def replay_limit(value: int | None = None) -> int:
    """The replay memory limit in bytes: `value`, else $D2C_REPLAY_LIMIT_BYTES, else the default."""
    if value is None:
        raw = os.environ.get(REPLAY_LIMIT_ENV)
        if raw is None or not raw.strip():
            return DEFAULT_REPLAY_LIMIT_BYTES
        try:
            value = int(raw)
        except ValueError:
            raise ValueError(f"${REPLAY_LIMIT_ENV} = {raw!r} must be a whole number of bytes") from None
    if value < 1:
        raise ValueError(f"the replay memory limit must be a positive number of bytes, got {value}")
    return value


def replay_memory_refusal(task_name: str, hp: Hyperparams, width: int, limit: int) -> str | None:
    """Why a program of `width` SAC candidates would hold too much replay memory (None: it fits, or PPO)."""
    if not isinstance(hp, SACHyperparams):
        return None
    task = get_task(task_name)
    per_candidate = replay_buffer_bytes(task.obs_size, task.action_size, hp)
    total = width * per_candidate
    if total <= limit:
        return None
    row = per_candidate // hp.max_replay_size
    return (f"{task_name}: the replay buffers of one program, {width} candidates x {per_candidate:,} bytes "
            f"(max_replay_size {hp.max_replay_size:,} x {row} bytes per transition) = {total:,} bytes, exceed the "
            f"replay memory limit of {limit:,} bytes (replay_limit_bytes or ${REPLAY_LIMIT_ENV}); train fewer "
            f"candidates per program (width <= {max(limit // per_candidate, 0)}) or lower max_replay_size")


def _check_unique(jobs: Sequence[TrainingJob]) -> None:
    for attr in ("candidate_id", "artifact_dir"):
        seen: set[str] = set()
        for job in jobs:
            value = os.path.abspath(job.artifact_dir) if attr == "artifact_dir" else job.candidate_id
            if value in seen:
                raise ValueError(f"two jobs of one batch share {attr} {value!r}; each candidate needs its own")
            seen.add(value)


# ---- compiled programs ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ProgramKey:
    task: str
    physics: str
    hp: Hyperparams
    reward_shas: tuple[str, ...]
    width: int
    eval_batch: int | None
    structure: Any  # the inputs' pytree structure (fixed per task unless height fields are involved)


@dataclass
class CompiledProgram:
    key: ProgramKey
    program: PPOProgram | SACProgram
    table: RewardTable
    executable: Any
    compile_s: float
    fingerprint: str  # sha256 of the lowered program without debug info: what the compilation caches key on


_PROGRAMS: dict[ProgramKey, CompiledProgram] = {}


def cached_programs() -> list[CompiledProgram]:
    return list(_PROGRAMS.values())


def clear_program_cache() -> None:
    """Forget this process's compiled programs, as a fresh process would start (the persistent
    compilation cache on disk is kept, so the next call traces and lowers, then loads from it)."""
    _PROGRAMS.clear()


def program_key(task_name: str, hp: Hyperparams, table: RewardTable, inputs, eval_batch: int | None,
                physics: str) -> ProgramKey:
    """What identifies a compiled program: task, physics, hyperparameters, reward table, width, inputs' structure."""
    return ProgramKey(task=task_name, physics=physics, hp=hp, reward_shas=table.shas, width=int(np.shape(inputs.seed)[0]),
                      eval_batch=eval_batch, structure=jax.tree_util.tree_structure(inputs))


def compiled_program(task_name: str, hp: Hyperparams, table: RewardTable, inputs: CandidateInputs,
                     eval_batch: int | None = None, physics: str = DEFAULT_PHYSICS) -> tuple[CompiledProgram, float]:
    """The executable training `inputs`' width of candidates, and the seconds this call spent compiling it."""
    key = program_key(task_name, hp, table, inputs, eval_batch, physics)
    if key in _PROGRAMS:
        return _PROGRAMS[key], 0.0
    start = time.perf_counter()
    program, lowered = lower_program(task_name, hp, table, inputs, eval_batch, physics)
    executable = lowered.compile()
    compile_s = time.perf_counter() - start
    _PROGRAMS[key] = CompiledProgram(key=key, program=program, table=table, executable=executable,
                                     compile_s=compile_s, fingerprint=fingerprint(lowered))
    return _PROGRAMS[key], compile_s


def make_program(task_name: str, hp: Hyperparams, table: RewardTable,
                 eval_batch: int | None = None, physics: str = DEFAULT_PHYSICS) -> PPOProgram | SACProgram:
    """The pure training function of the task's algorithm (PPO or SAC, as the hyperparameters say)."""
    program_type = PPOProgram if hp.algorithm == "ppo" else SACProgram
    return program_type(template_env(task_name, physics), hp, table, eval_batch=eval_batch)


def lower_program(task_name: str, hp: Hyperparams, table: RewardTable, inputs: CandidateInputs,
                  eval_batch: int | None = None, physics: str = DEFAULT_PHYSICS):
    """(program, jax Lowered) of the batched trainer for these inputs' shapes (traced, not compiled).

    JAX's in-process trace caches are cleared first: lowered from warm caches, the same program
    comes out as a different module (nested functions deduplicated differently; measured with
    jax 0.10.2), which the persistent compilation cache, keyed on the module, would miss. Lowered
    cold, it is the same module in every process. Executables already built stay valid; other
    jitted functions of the process are traced again on their next call.
    """
    jax.clear_caches()
    program = make_program(task_name, hp, table, eval_batch, physics)

    # Two named functions, so that compile events tell the programs apart (PROGRAM_NAMES).
    def batched_ppo_train(inputs: CandidateInputs):
        return jax.vmap(program.train)(inputs)

    def batched_sac_train(inputs: CandidateInputs):
        return jax.vmap(program.train)(inputs)

    function = batched_ppo_train if hp.algorithm == "ppo" else batched_sac_train
    return program, jax.jit(function).lower(inputs)


def fingerprint(lowered) -> str:
    """sha256 of a lowered program's text without debug info (source locations excluded)."""
    try:
        text = lowered.as_text(debug_info=False)
    except TypeError:  # a JAX whose as_text has no debug_info switch prints none by default
        text = lowered.as_text()
    return hashlib.sha256(text.encode()).hexdigest()


def reward_table(task, prepared: Sequence[PreparedJob], reward_sources: Sequence[str] | None = None) -> RewardTable:
    """The table of the jobs' distinct rewards, or of `reward_sources` (which must contain every job's reward)."""
    loaded: dict[str, LoadedReward] = {p.reward.sha256: p.reward for p in prepared}
    if reward_sources is not None:
        extra = {}
        for source in reward_sources:
            slot = slot_of(source, None)
            if slot.sha256 not in loaded and slot.sha256 not in extra:
                extra[slot.sha256] = load_reward(task, source)
        missing = sorted({p.reward.sha256 for p in prepared} - {slot_of(s, None).sha256 for s in reward_sources})
        if missing:
            raise ValueError(f"reward_sources lacks the reward program(s) {', '.join(m[:12] for m in missing)} of "
                             "the jobs; it must list every job's reward")
        order = [slot_of(s, None).sha256 for s in reward_sources]
        loaded = {**loaded, **extra}
        return RewardTable(task, [slot_of(loaded[sha].source, loaded[sha].fn) for sha in order])
    return RewardTable(task, [slot_of(r.source, r.fn) for r in loaded.values()])


def batch_inputs(prepared: Sequence[PreparedJob], table: RewardTable, width: int) -> CandidateInputs:
    """Stacked inputs of the jobs, padded to `width` with copies of the first job."""
    if not 0 < len(prepared) <= width:
        raise ValueError(f"a chunk holds 1..width = {width} candidates, got {len(prepared)}")
    chunk = list(prepared) + [prepared[0]] * (width - len(prepared))
    template = template_env(chunk[0].task.name, chunk[0].job.physics).sys
    loaded = [load_system(p.xml) for p in chunk]
    return CandidateInputs(
        sys=stack_systems(common_structure(loaded, template)),
        init_q=jp.stack([initial_pose(s) for s in loaded]),
        reward_index=jp.asarray([table.index(p.reward.sha256) for p in chunk], dtype=jp.int32),
        seed=jp.asarray([p.job.seed for p in chunk], dtype=jp.int32))


# ---- training ----------------------------------------------------------------------------------------------
@dataclass
class BatchRun:
    """Results in job order, and what each program call cost (for benchmarks)."""

    results: list[CandidateResult]
    calls: list[BatchTiming]


def _emit(progress, p: PreparedJob, phase: str, steps: int, started: float, cache_hit: bool | None = None,
          steps_per_second: float | None = None) -> None:
    if progress is not None:
        progress(training.ProgressEvent(candidate_id=p.job.candidate_id, phase=phase, steps=steps,
                                        total_steps=p.hp.expected_env_steps(), elapsed_s=time.perf_counter() - started,
                                        cache_hit=cache_hit, steps_per_second=steps_per_second))


def divergence(out: Outputs) -> str | None:
    """What is non-finite in one candidate's host-side outputs (None: all finite)."""
    if not all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves((out.normalizer, out.policy))):
        return "training diverged: non-finite policy or normaliser parameters"
    bad = sorted(k for k, v in out.evaluations.sums.items() if not np.all(np.isfinite(v)))
    if bad:
        return f"non-finite evaluation sums of {', '.join(bad[:6])}"
    return None


def train_chunk(chunk: Sequence[PreparedJob], table: RewardTable, width: int, eval_batch: int | None = None,
                progress: training.ProgressFn | None = None,
                started: float | None = None) -> tuple[list[CandidateResult | None], dict[str, str], BatchTiming]:
    """One program call: `chunk` (at most `width` checked jobs of one (task, budget) group) trained together,
    padded to `width`, with the reward programs of `table` (which must hold every job's reward).

    Returns (results in chunk order, None where diverged; {candidate_id: why diverged}; the call's timing,
    with the XLA compilations and persistent-cache loads of the program counted). `started`: the
    perf_counter time the caller's work began (wall times run from it; default now). The caller
    configures the compilation cache and installs brax_compat first (run_batch does).
    """
    started = time.perf_counter() if started is None else started
    chunk = list(chunk)
    task, hp = chunk[0].task, chunk[0].hp
    inputs = batch_inputs(chunk, table, width)
    for p in chunk:
        write_inputs(p)
        _emit(progress, p, "compiling", 0, started)
    with CompileCounter() as counter:  # only this program's events count (PROGRAM_NAMES), not small helpers
        compiled, compile_s = compiled_program(task.name, hp, table, inputs, eval_batch, chunk[0].job.physics)
        name = PROGRAM_NAMES[hp.algorithm]
        # Served by this process's cache (no compile at all) or by the persistent cache (loaded, not compiled).
        cache_hit = compile_s == 0.0 or (counter.cache_loads(name) > 0 and counter.compiles(name) == 0)
        for p in chunk:
            _emit(progress, p, "training", 0, started, cache_hit=cache_hit)
        run_start = time.perf_counter()
        outputs = jax.device_get(jax.block_until_ready(compiled.executable(inputs)))
        ended = time.perf_counter()
    timing = BatchTiming(started=started, compile_s=compile_s, run_s=ended - run_start,
                         width=width, candidates=len(chunk), fingerprint=compiled.fingerprint,
                         algorithm=hp.algorithm, ended=ended,
                         env_steps=sum(env_steps(take(outputs, i).env_steps) for i in range(len(chunk))),
                         compiles=counter.compiles(name), cache_loads=counter.cache_loads(name),
                         call_id=uuid.uuid4().hex)
    results: list[CandidateResult | None] = []
    diverged: dict[str, str] = {}
    for i, p in enumerate(chunk):
        out = take(outputs, i)
        why = divergence(out)
        if why is not None:  # no result.json: the folder stays incomplete, as after a failed run
            diverged[p.job.candidate_id] = why
            results.append(None)
            continue
        taken = env_steps(out.env_steps)
        _emit(progress, p, "writing", taken, started, cache_hit=cache_hit,
              steps_per_second=taken / timing.run_s if timing.run_s > 0 else None)
        result = write_result(p, out, curve_steps=compiled.program.curve_steps(),
                              reward_keys=table.keys_of(table.index(p.reward.sha256)),
                              template_env=template_env(task.name, p.job.physics), timing=timing)
        _emit(progress, p, "done", result.steps.actual, started, cache_hit=cache_hit)
        results.append(result)
    return results, diverged, timing


def table_for(task, group: Sequence[PreparedJob], reward_sources: Sequence[str] | None = None) -> RewardTable:
    """reward_table, except that a group continuing checkpointed candidates (halving survivors) gets the reward
    table their checkpoints were written with, when they agree on one that holds every job's reward: the
    same program as their earlier segments, no new compilation, results equal to a straight run."""
    if reward_sources is None:
        from services.trainer_worker.batched.segments import read_reward_table, saved_segments

        recorded = [read_reward_table(p.job.artifact_dir) for p in group if saved_segments(p.job.artifact_dir)]
        recorded = [r for r in recorded if r is not None]
        if recorded and all(r == recorded[0] for r in recorded):
            shas = {slot_of(s, None).sha256 for s in recorded[0]}
            if all(p.reward.sha256 in shas for p in group):
                reward_sources = recorded[0]
    return reward_table(task, group, reward_sources)


def stops_of(group: Sequence[PreparedJob]) -> dict[int | None, list[PreparedJob]]:
    """A group's jobs by their `stop_at_steps` (halving rungs train separately from full-budget jobs)."""
    out: dict[int | None, list[PreparedJob]] = {}
    for p in group:
        out.setdefault(p.job.stop_at_steps, []).append(p)
    return out


def train_any_chunk(chunk: Sequence[PreparedJob], table: RewardTable, width: int, eval_batch: int | None = None,
                    progress: training.ProgressFn | None = None, started: float | None = None, *,
                    segmented: bool = False, stop_at_steps: int | None = None):
    """train_chunk, or its segmented form (segmented.py) when asked, for a step target (a halving rung), or
    when a candidate of the chunk has a checkpoint to continue from."""
    from services.trainer_worker.batched import segmented as seg
    from services.trainer_worker.batched.segments import saved_segments

    if segmented or stop_at_steps is not None or any(saved_segments(p.job.artifact_dir) for p in chunk):
        return seg.train_chunk_segmented(chunk, table, width, eval_batch, progress, started,
                                         stop_at_steps=stop_at_steps)
    return train_chunk(chunk, table, width, eval_batch, progress, started)


def run_batch(jobs: Sequence[TrainingJob], progress: training.ProgressFn | None = None, *,
              width: int | None = None, reward_sources: Sequence[str] | None = None, resume: bool = True,
              compilation_cache_dir: str | os.PathLike | None = None, eval_batch: int | None = None,
              replay_limit_bytes: int | None = None, segmented: bool = False) -> BatchRun:
    """train_batch, also returning each program call's timing."""
    started = time.perf_counter()
    if width is not None and width < 1:
        raise ValueError(f"width must be a positive number of candidates, got {width}")
    prepared, rejected = check_batch(jobs, width=width, replay_limit_bytes=replay_limit_bytes)
    if rejected:
        accepted = [p.job for p in prepared]
        raise BatchRejected(rejected, accepted)
    by_id: dict[str, CandidateResult | None] = {}
    diverged: dict[str, str] = {}
    todo: list[PreparedJob] = []
    for p in prepared:
        done = artifacts.completed_result(p.job.artifact_dir, p.fingerprint) if resume else None
        if done is not None:
            by_id[p.job.candidate_id] = done
        else:
            todo.append(p)
    groups = groups_of(todo)

    calls: list[BatchTiming] = []
    if groups:
        training.configure_compilation_cache(compilation_cache_dir)
        brax_compat.install()
    for (task_name, _, _), group in groups.items():
        table = table_for(get_task(task_name), group, reward_sources)
        w = width or len(group)
        for stop, same_stop in stops_of(group).items():
            for start in range(0, len(same_stop), w):
                chunk = same_stop[start:start + w]
                results, failed, timing = train_any_chunk(chunk, table, w, eval_batch, progress, started,
                                                          segmented=segmented, stop_at_steps=stop)
                calls.append(timing)
                diverged.update(failed)
                by_id.update({p.job.candidate_id: r for p, r in zip(chunk, results, strict=True)})
    ordered = [by_id[j.candidate_id] for j in jobs]
    if diverged:
        raise TrainingDiverged(diverged, ordered, calls)
    return BatchRun(results=ordered, calls=calls)


def train_batch(jobs: Sequence[TrainingJob], progress: training.ProgressFn | None = None, *,
                width: int | None = None, reward_sources: Sequence[str] | None = None, resume: bool = True,
                compilation_cache_dir: str | os.PathLike | None = None, eval_batch: int | None = None,
                replay_limit_bytes: int | None = None, segmented: bool = False) -> list[CandidateResult]:
    """Train and evaluate `jobs` (same-task jobs with the same budget train together, PPO or SAC); results in
    job order.

    `width`: candidates per compiled program (default: the group's size). Keep it fixed across
    rounds (e.g. 16) so that every round of a task reuses one executable; smaller chunks are padded.
    `reward_sources`: the reward programs that make up the program's reward table (default: the
    jobs' distinct rewards); give the round's full set to train a subset with the very program of
    the full round (bitwise-equal results). `eval_batch`: evaluation runs done at once (default:
    all in parallel; lower it to bound GPU memory). `replay_limit_bytes`: the replay memory one SAC
    program may hold (check_batch). Raises BatchRejected (nothing trained) when a job is unusable,
    TrainingDiverged (the others written, their results attached) when some candidates trained to
    non-finite values. `segmented`: train epoch by epoch with a checkpoint per candidate after each
    (segmented.py; a killed call's rerun continues from the last one, same results bit for bit).
    A job with `stop_at_steps` (a halving rung) trains segmented to that point and comes back as a
    PartialTraining; its checkpoints stay, and the same job without it continues from them.
    """
    return run_batch(jobs, progress, width=width, reward_sources=reward_sources, resume=resume,
                     compilation_cache_dir=compilation_cache_dir, eval_batch=eval_batch,
                     replay_limit_bytes=replay_limit_bytes, segmented=segmented).results
