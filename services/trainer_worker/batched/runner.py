"""train_batch(jobs) -> list[CandidateResult]: train same-task candidates together in one compiled program.

The trainer-pool entry point beside `train_candidate` (services/trainer_worker/training.py), with
the same inputs (TrainingJob), outputs (CandidateResult) and artifact layout. Order of work:

1. check every job (task, budget, design, reward, and that the design's compiled model has the
   task's structure); any refusal raises BatchRejected before anything is trained or written;
2. return completed results of jobs already done (`resume`), group the rest by (task, budget);
3. PPO groups train in chunks of `width` candidates, padded to `width` with copies of the chunk's
   first candidate (their outputs are discarded): one compiled program per (task, budget, width,
   reward table), cached in this process and in JAX's persistent compilation cache; SAC groups
   train one by one with `train_candidate` (no batched SAC yet);
4. each candidate's artifacts are written as train_candidate writes them, result.json last.

What is traced (may change without recompiling) and what is compiled in: docs/batched-training.md.
"""

from __future__ import annotations

import hashlib
import os
import time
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
from services.trainer_worker.batched.ppo import CandidateInputs, PPOOutputs, PPOProgram
from services.trainer_worker.batched.results import BatchTiming, PreparedJob, write_inputs, write_result
from services.trainer_worker.batched.reward_dispatch import RewardTable, component_keys, slot_of
from services.trainer_worker.batched.stacking import (
    StructureMismatch,
    common_structure,
    initial_pose,
    load_system,
    stack_systems,
    take,
)
from services.trainer_worker.errors import CandidateRejected
from services.trainer_worker.hyperparams import PPOHyperparams
from services.trainer_worker.job import TrainingJob
from services.trainer_worker.result import CandidateResult
from services.trainer_worker.reward_loading import LoadedReward, load_reward
from shared.tasks import get_task

PROGRAM_NAME = "batched_ppo_train"  # the jitted function's name, as compile events report it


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

    `diverged`: candidate_id -> what was non-finite; `results`: in job order, None where diverged.
    Deterministic for a given job: retrying it gives the same divergence.
    """

    def __init__(self, diverged: dict[str, str], results: list[CandidateResult | None]):
        self.diverged = diverged
        self.results = results
        details = "; ".join(f"{cid}: {why}" for cid, why in diverged.items())
        super().__init__(f"{len(diverged)} of {len(results)} candidates diverged (nothing written for them): "
                         f"{details}")


# ---- checking ---------------------------------------------------------------------------------------
def prepare_job(job: TrainingJob) -> PreparedJob:
    """The checked inputs of one job, or CandidateRejected naming what is wrong."""
    task, hp, xml, reward = training.prepare_inputs(job)
    component_keys(task, reward.fn)  # the reward traces with the task's shapes (else CandidateRejected)
    if hp.algorithm == "ppo":
        try:
            common_structure([load_system(xml)], template_env(task.name).sys)
        except StructureMismatch as exc:
            raise CandidateRejected("design", str(exc).replace("design 0", "the design", 1)) from None
    return PreparedJob(job=job, task=task, hp=hp, xml=xml, reward=reward, fingerprint=job.fingerprint())


def check_batch(jobs: Sequence[TrainingJob]) -> tuple[list[PreparedJob], dict[str, CandidateRejected]]:
    """(prepared jobs, {candidate_id: why rejected}) without training anything."""
    _check_unique(jobs)
    prepared, rejected = [], {}
    for job in jobs:
        try:
            prepared.append(prepare_job(job))
        except CandidateRejected as exc:
            rejected[job.candidate_id] = exc
    return prepared, rejected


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
    hp: PPOHyperparams
    reward_shas: tuple[str, ...]
    width: int
    eval_batch: int | None
    structure: Any  # the inputs' pytree structure (fixed per task unless height fields are involved)


@dataclass
class CompiledProgram:
    key: ProgramKey
    program: PPOProgram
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


def compiled_program(task_name: str, hp: PPOHyperparams, table: RewardTable, inputs: CandidateInputs,
                     eval_batch: int | None = None) -> tuple[CompiledProgram, float]:
    """The executable training `inputs`' width of candidates, and the seconds this call spent compiling it."""
    width = int(np.shape(inputs.seed)[0])
    key = ProgramKey(task=task_name, hp=hp, reward_shas=table.shas, width=width, eval_batch=eval_batch,
                     structure=jax.tree_util.tree_structure(inputs))
    if key in _PROGRAMS:
        return _PROGRAMS[key], 0.0
    start = time.perf_counter()
    program, lowered = lower_program(task_name, hp, table, inputs, eval_batch)
    executable = lowered.compile()
    compile_s = time.perf_counter() - start
    _PROGRAMS[key] = CompiledProgram(key=key, program=program, table=table, executable=executable,
                                     compile_s=compile_s, fingerprint=fingerprint(lowered))
    return _PROGRAMS[key], compile_s


def lower_program(task_name: str, hp: PPOHyperparams, table: RewardTable, inputs: CandidateInputs,
                  eval_batch: int | None = None):
    """(PPOProgram, jax Lowered) of the batched trainer for these inputs' shapes (traced, not compiled).

    JAX's in-process trace caches are cleared first: lowered from warm caches, the same program
    comes out as a different module (nested functions deduplicated differently; measured with
    jax 0.10.2), which the persistent compilation cache, keyed on the module, would miss. Lowered
    cold, it is the same module in every process. Executables already built stay valid; other
    jitted functions of the process are traced again on their next call.
    """
    jax.clear_caches()
    program = PPOProgram(template_env(task_name), hp, table, eval_batch=eval_batch)

    def batched_ppo_train(inputs: CandidateInputs):
        return jax.vmap(program.train)(inputs)

    return program, jax.jit(batched_ppo_train).lower(inputs)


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
    template = template_env(chunk[0].task.name).sys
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


def _emit(progress, p: PreparedJob, phase: str, steps: int, started: float) -> None:
    if progress is not None:
        progress(training.ProgressEvent(candidate_id=p.job.candidate_id, phase=phase, steps=steps,
                                        total_steps=p.hp.expected_env_steps(), elapsed_s=time.perf_counter() - started))


def divergence(out: PPOOutputs) -> str | None:
    """What is non-finite in one candidate's host-side outputs (None: all finite)."""
    if not all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves((out.normalizer, out.policy))):
        return "training diverged: non-finite policy or normaliser parameters"
    bad = sorted(k for k, v in out.evaluations.sums.items() if not np.all(np.isfinite(v)))
    if bad:
        return f"non-finite evaluation sums of {', '.join(bad[:6])}"
    return None


def _train_ppo_chunk(chunk: list[PreparedJob], table: RewardTable, width: int, eval_batch: int | None,
                     progress, started: float) -> tuple[list[CandidateResult | None], dict[str, str], BatchTiming]:
    task, hp = chunk[0].task, chunk[0].hp
    inputs = batch_inputs(chunk, table, width)
    for p in chunk:
        write_inputs(p)
        _emit(progress, p, "compiling", 0, started)
    compiled, compile_s = compiled_program(task.name, hp, table, inputs, eval_batch)
    for p in chunk:
        _emit(progress, p, "training", 0, started)
    run_start = time.perf_counter()
    outputs = jax.device_get(jax.block_until_ready(compiled.executable(inputs)))
    timing = BatchTiming(started=started, compile_s=compile_s, run_s=time.perf_counter() - run_start,
                         width=width, candidates=len(chunk), fingerprint=compiled.fingerprint)
    results: list[CandidateResult | None] = []
    diverged: dict[str, str] = {}
    for i, p in enumerate(chunk):
        out = take(outputs, i)
        why = divergence(out)
        if why is not None:  # no result.json: the folder stays incomplete, as after a failed run
            diverged[p.job.candidate_id] = why
            results.append(None)
            continue
        _emit(progress, p, "writing", hp.expected_env_steps(), started)
        result = write_result(p, out, curve_steps=compiled.program.curve_steps(),
                              reward_keys=table.keys_of(table.index(p.reward.sha256)),
                              template_env=template_env(task.name), timing=timing)
        _emit(progress, p, "done", result.steps.actual, started)
        results.append(result)
    return results, diverged, timing


def run_batch(jobs: Sequence[TrainingJob], progress: training.ProgressFn | None = None, *,
              width: int | None = None, reward_sources: Sequence[str] | None = None, resume: bool = True,
              compilation_cache_dir: str | os.PathLike | None = None, eval_batch: int | None = None) -> BatchRun:
    """train_batch, also returning each program call's timing."""
    started = time.perf_counter()
    prepared, rejected = check_batch(jobs)
    if rejected:
        accepted = [p.job for p in prepared]
        raise BatchRejected(rejected, accepted)
    if width is not None and width < 1:
        raise ValueError(f"width must be a positive number of candidates, got {width}")
    by_id: dict[str, CandidateResult | None] = {}
    diverged: dict[str, str] = {}
    todo: list[PreparedJob] = []
    for p in prepared:
        done = artifacts.completed_result(p.job.artifact_dir, p.fingerprint) if resume else None
        if done is not None:
            by_id[p.job.candidate_id] = done
        else:
            todo.append(p)
    groups: dict[tuple[str, Any], list[PreparedJob]] = {}
    for p in todo:
        groups.setdefault((p.task.name, p.hp), []).append(p)

    calls: list[BatchTiming] = []
    if groups:
        training.configure_compilation_cache(compilation_cache_dir)
        brax_compat.install()
    for (task_name, hp), group in groups.items():
        if hp.algorithm != "ppo":  # no batched SAC yet: one by one, exactly as train_candidate trains
            for p in group:
                by_id[p.job.candidate_id] = training.train_candidate(
                    p.job, progress, resume=resume, compilation_cache_dir=compilation_cache_dir)
            continue
        table = reward_table(get_task(task_name), group, reward_sources)
        w = width or len(group)
        for start in range(0, len(group), w):
            chunk = group[start:start + w]
            results, failed, timing = _train_ppo_chunk(chunk, table, w, eval_batch, progress, started)
            calls.append(timing)
            diverged.update(failed)
            by_id.update({p.job.candidate_id: r for p, r in zip(chunk, results, strict=True)})
    ordered = [by_id[j.candidate_id] for j in jobs]
    if diverged:
        raise TrainingDiverged(diverged, ordered)
    return BatchRun(results=ordered, calls=calls)


def train_batch(jobs: Sequence[TrainingJob], progress: training.ProgressFn | None = None, *,
                width: int | None = None, reward_sources: Sequence[str] | None = None, resume: bool = True,
                compilation_cache_dir: str | os.PathLike | None = None,
                eval_batch: int | None = None) -> list[CandidateResult]:
    """Train and evaluate `jobs` (same-task PPO jobs train together); results in job order.

    `width`: candidates per compiled program (default: the group's size). Keep it fixed across
    rounds (e.g. 16) so that every round of a task reuses one executable; smaller chunks are padded.
    `reward_sources`: the reward programs that make up the program's reward table (default: the
    jobs' distinct rewards); give the round's full set to train a subset with the very program of
    the full round (bitwise-equal results). `eval_batch`: evaluation runs done at once (default:
    all in parallel; lower it to bound GPU memory). Raises BatchRejected (nothing trained) when a
    job is unusable, TrainingDiverged (the others written, their results attached) when some
    candidates trained to non-finite values.
    """
    return run_batch(jobs, progress, width=width, reward_sources=reward_sources, resume=resume,
                     compilation_cache_dir=compilation_cache_dir, eval_batch=eval_batch).results
