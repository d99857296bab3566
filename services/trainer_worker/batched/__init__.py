"""Batched training: same-task candidates trained together in one compiled program (docs/batched-training.md).

Public API (imported lazily; every module here imports JAX and Brax):
- `train_batch(jobs, progress=None, *, width=None, reward_sources=None, ...) -> list[CandidateResult]`
- `run_batch(...)` (train_batch plus each program call's timing), `check_batch(jobs)`, `BatchRejected`,
  `TrainingDiverged`
- `CompileCounter` (compilations and persistent-cache loads, from jax.monitoring)
"""

from __future__ import annotations

from importlib import import_module

_EXPORTS = {
    "train_batch": "services.trainer_worker.batched.runner",
    "run_batch": "services.trainer_worker.batched.runner",
    "check_batch": "services.trainer_worker.batched.runner",
    "BatchRejected": "services.trainer_worker.batched.runner",
    "TrainingDiverged": "services.trainer_worker.batched.runner",
    "BatchRun": "services.trainer_worker.batched.runner",
    "clear_program_cache": "services.trainer_worker.batched.runner",
    "BatchTiming": "services.trainer_worker.batched.results",
    "CompileCounter": "services.trainer_worker.batched.compile_count",
    "StructureMismatch": "services.trainer_worker.batched.stacking",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'services.trainer_worker.batched' has no attribute {name!r}")
