"""One candidate's slice of a batched training → the artifacts and CandidateResult train_candidate writes.

Same files, same formats, same order (services/trainer_worker/artifacts.py): job.json, design.xml
and reward.py before training; policy.msgpack, curve.json, rollout.npz after; result.json last.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from services.trainer_worker import artifacts, evaluation, policy_io, training
from services.trainer_worker.batched.evaluate import EvaluationRuns
from services.trainer_worker.job import TrainingJob
from services.trainer_worker.result import CandidateResult, CurvePoint, PolicyInfo, StepCounts, TimingInfo
from services.trainer_worker.reward_loading import LoadedReward
from shared.envs.codesign_env import SCORE_2D

TRAINER_NAMES = {"ppo": "batched_ppo", "sac": "batched_sac"}  # result.device["trainer"]
TRAINER_NAME = TRAINER_NAMES["ppo"]


@dataclass(frozen=True)
class PreparedJob:
    """A job whose task, budget, design and reward were checked (training.prepare_inputs)."""

    job: TrainingJob
    task: object
    hp: object
    xml: str
    reward: LoadedReward
    fingerprint: str


@dataclass(frozen=True)
class BatchTiming:
    """What one batched program call cost; every candidate of the call shares it."""

    started: float  # time.perf_counter() when train_batch began (a result's wall time ends at its writing)
    compile_s: float  # lowering + XLA compilation in this call (0 when the program was cached)
    run_s: float  # the compiled program: training and every evaluation run
    width: int  # candidates the program trains at once (padding included)
    candidates: int  # real candidates in the call
    fingerprint: str = ""  # the program's (runner.fingerprint): equal fingerprints, one compilation
    algorithm: str = "ppo"
    ended: float = 0.0  # time.perf_counter() when the program's outputs were on the host
    env_steps: int = 0  # training env steps of the call's real candidates, all together
    compiles: int | None = None  # executables XLA compiled for the program in this call (CompileCounter)
    cache_loads: int | None = None  # executables loaded from the persistent compilation cache instead
    call_id: str = ""  # unique per program call: what the call's candidates share (TimingInfo.call_id)

    @property
    def steps_per_second(self) -> float:
        """The call's throughput: its candidates' training env steps per second of compilation and run."""
        seconds = self.compile_s + self.run_s
        return self.env_steps / seconds if seconds > 0 else 0.0


def write_inputs(p: PreparedJob) -> None:
    """job.json, design.xml and reward.py, before training (as train_candidate does)."""
    directory = artifacts.prepare(p.job.artifact_dir)
    artifacts.atomic_write_text(directory / artifacts.JOB, p.job.model_dump_json(indent=1))
    artifacts.atomic_write_text(directory / artifacts.DESIGN, p.xml)
    artifacts.atomic_write_text(directory / artifacts.REWARD, p.reward.source)


def episode_batch(runs: EvaluationRuns, index: int, deterministic: bool, max_steps: int) -> evaluation.EpisodeBatch:
    """Evaluation run `index` of one candidate's host-side outputs as evaluation.EpisodeBatch."""
    f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
    return evaluation.EpisodeBatch(
        sums={k: f64(v[index]) for k, v in runs.sums.items()}, length=f64(runs.length[index]),
        fell=f64(runs.fell[index]), start_xy=f64(runs.start_xy[index]), end_xy=f64(runs.end_xy[index]),
        first_qpos=np.asarray(runs.first_qpos[index], np.float32),
        first_counted=np.asarray(runs.first_counted[index]) > 0, deterministic=deterministic, max_steps=max_steps)


def env_steps(counter) -> int:
    """brax's UInt64 step counter (host arrays) as an int."""
    return (int(np.asarray(counter.hi)) << 32) | int(np.asarray(counter.lo))


def write_result(p: PreparedJob, out, *, curve_steps: list[int], reward_keys: tuple[str, ...],
                 template_env, timing: BatchTiming) -> CandidateResult:
    """Write policy, curve, rollout and (last) result.json of one candidate; `out` is its host-side slice of
    the program's outputs (ppo.PPOOutputs or sac.SACOutputs: both carry normalizer, policy, env_steps and
    evaluations)."""
    hp, task, job = p.hp, p.task, p.job
    runs = out.evaluations
    points = len(curve_steps)
    steps = env_steps(out.env_steps)
    train_time = timing.compile_s + timing.run_s
    curve = []
    for i, step in enumerate(curve_steps):
        batch = episode_batch(runs, i, False, hp.episode_length)
        # One program runs training and every evaluation, so a point's time is apportioned by env steps.
        curve.append(CurvePoint(steps=step, eval_reward=float(batch.sums["reward"].mean()),
                                s=float(batch.sums[SCORE_2D].mean()),
                                time_s=timing.compile_s + timing.run_s * step / max(steps, 1),
                                source="d2c_evaluator"))
    stochastic = episode_batch(runs, points, False, hp.episode_length)
    deterministic = episode_batch(runs, points + 1, True, hp.episode_length)
    summaries = {}
    for name, batch in (("stochastic", stochastic), ("deterministic", deterministic)):
        summary = evaluation.summarize(batch)
        # Every slot of the reward table reports the union of components; keep this program's own.
        own = {k: v for k, v in summary.reward_components.items() if k in reward_keys}
        summaries[name] = summary.model_copy(update={"reward_components": own})

    directory = Path(job.artifact_dir)
    policy_info = PolicyInfo(file=artifacts.POLICY, algorithm=hp.algorithm, observation_size=task.obs_size,
                             action_size=task.action_size, normalize_observations=hp.normalize_observations,
                             network=policy_io.network_config(hp.algorithm))
    # The perturbed-model evaluation (robustness.py), after the program, before result.json.
    robust = training.robustness_of(job, p.xml, hp, policy_info, (out.normalizer, out.policy),
                                    summaries["stochastic"].s)
    artifacts.atomic_write_bytes(directory / artifacts.POLICY, policy_io.policy_bytes((out.normalizer, out.policy)))
    artifacts.atomic_write_json(directory / artifacts.CURVE, [c.model_dump() for c in curve])
    artifacts.atomic_write_bytes(directory / artifacts.ROLLOUT,
                                 training.rollout_npz(task.name, template_env, hp, deterministic))
    head = summaries["stochastic"]
    device = {**training.device_info(), "trainer": TRAINER_NAMES[hp.algorithm], "batch_width": timing.width,
              "batch_candidates": timing.candidates}
    result = CandidateResult(
        candidate_id=job.candidate_id, task=task.name, fingerprint=p.fingerprint, seed=job.seed, params=job.params,
        xml_sha256=hashlib.sha256(p.xml.encode()).hexdigest(), reward_sha256=p.reward.sha256,
        reward_is_stock=p.reward.is_stock, reward_loaded_as=p.reward.how, algorithm=hp.algorithm,
        budget_profile=job.budget.profile, physics=job.physics, overrides=dict(job.budget.overrides), hyperparameters=hp.model_dump(),
        steps=StepCounts(requested=hp.num_timesteps, actual=steps, expected=hp.expected_env_steps()),
        s=head.s, s_std=head.s_std, s_3d=head.s_3d, s_3d_std=head.s_3d_std, evaluation=summaries,
        timing=TimingInfo(wall_time_s=time.perf_counter() - timing.started, train_time_s=train_time, eval_time_s=0.0,
                          steps_per_second=steps / train_time if train_time > 0 else 0.0,
                          brax_steps_per_second=None, compile_s=timing.compile_s, batch_width=timing.width,
                          batch_candidates=timing.candidates,
                          batch_wall_time_s=(timing.ended - timing.started) if timing.ended else None,
                          batch_steps_per_second=timing.steps_per_second if timing.env_steps else None,
                          compiles=timing.compiles, cache_loads=timing.cache_loads,
                          call_id=timing.call_id or None),
        robustness=robust, policy=policy_info,
        artifacts={"result": artifacts.RESULT, "job": artifacts.JOB, "policy": artifacts.POLICY,
                   "curve": artifacts.CURVE, "rollout": artifacts.ROLLOUT, "design": artifacts.DESIGN,
                   "reward": artifacts.REWARD},
        versions=training.versions(), device=device, created_at=datetime.now(UTC).isoformat(timespec="seconds"))
    artifacts.atomic_write_text(directory / artifacts.RESULT, result.model_dump_json(indent=1))
    return result
