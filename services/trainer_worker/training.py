"""train_candidate(job) -> CandidateResult: train with brax PPO/SAC, evaluate, write the artifacts.

The same function runs in the CLI, in a Ray trainer actor and in a GPU benchmark: nothing in it
depends on where it runs. Order of work (docs/training.md):

1. resolve the budget, check the design and the reward (CandidateRejected: nothing trained);
2. return the existing result if the artifact directory already holds this very job's result;
3. write job.json, design.xml and reward.py; train (progress events along the way); record the
   training curve;
4. evaluate stochastic and deterministic policies, then the stochastic one on the job's perturbed
   models (robustness.py; docs/evaluation.md);
5. write policy.msgpack, curve.json, rollout.npz, then result.json last.
"""

from __future__ import annotations

import hashlib
import io
import os
import platform
import time
import uuid
from datetime import UTC, datetime
from importlib import metadata

import shared.quiet_imports  # noqa: F401  (must run before brax and mujoco.mjx are imported)

# isort: split
import jax
import numpy as np

from services.trainer_worker import artifacts, brax_compat, evaluation, policy_io
from services.trainer_worker.batched.compile_count import CompileCounter
from services.trainer_worker.compilation_cache import configure_compilation_cache
from services.trainer_worker.design_input import design_xml
from services.trainer_worker.errors import CandidateRejected
from services.trainer_worker.hyperparams import HyperparamsError, PPOHyperparams
from services.trainer_worker.job import TrainingJob
from services.trainer_worker.progress import Phase, ProgressEvent, ProgressFn
from services.trainer_worker.result import (
    CandidateResult,
    CurvePoint,
    PolicyInfo,
    StepCounts,
    TimingInfo,
)
from services.trainer_worker.reward_loading import load_reward
from shared.envs.codesign_env import SCORE_2D, CoDesignEnv
from shared.tasks import UnknownTask, get_task


# ---- process set-up --------------------------------------------------------------------------------
def versions() -> dict[str, str]:
    def version(dist: str) -> str:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return "not installed"

    return {"python": platform.python_version(), "jax": jax.__version__, "jaxlib": version("jaxlib"),
            "brax": version("brax"), "mujoco": version("mujoco"), "mujoco_mjx": version("mujoco-mjx"),
            "flax": version("flax"), "numpy": np.__version__, "debate2create": version("debate2create")}


def device_info() -> dict[str, str | int]:
    device = jax.devices()[0]
    return {"platform": device.platform, "device_kind": device.device_kind, "count": jax.local_device_count(),
            "host": platform.node()}


# ---- the job's inputs ------------------------------------------------------------------------------
def prepare_inputs(job: TrainingJob):
    """(task, hyperparameters, xml, loaded reward) of a job, or CandidateRejected naming what is wrong."""
    try:
        task = get_task(job.task)
    except UnknownTask as exc:
        raise CandidateRejected("task", str(exc)) from None
    try:
        hp = job.hyperparams()
    except HyperparamsError as exc:
        raise CandidateRejected("hyperparameters", str(exc)) from None
    xml = design_xml(task, job.params, job.xml, job.physics)
    reward = load_reward(task, job.reward_source, job.reward_report)
    return task, hp, xml, reward


def _probe(env: CoDesignEnv) -> None:
    """Trace one reset and step abstractly: a reward that reads a missing key or returns the wrong shape
    fails here, in a second, instead of inside a minute of brax compilation."""
    def one_step(key):
        state = env.reset(key)
        return env.step(state, jax.numpy.zeros(env.action_size))

    try:
        jax.eval_shape(one_step, jax.random.PRNGKey(0))
    except Exception as exc:  # any trace-time failure is the reward's (the design already compiled)
        message = f"{type(exc).__name__}: {exc}".strip().splitlines()[0][:300]
        raise CandidateRejected("reward", f"reward program fails when traced in the environment: {message}") from None


# ---- training --------------------------------------------------------------------------------------
class _Recorder:
    """Collects the curve and the step count from brax's callbacks and turns them into progress events."""

    def __init__(self, job: TrainingJob, expected: int, progress: ProgressFn | None):
        self.job, self.expected, self.progress = job, expected, progress
        self.started = time.perf_counter()
        self.curve: list[CurvePoint] = []
        self.actual_steps = 0
        self.brax_sps: float | None = None

    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    counter: CompileCounter | None = None  # the candidate's compilations so far (set when training starts)

    def cache_hit(self) -> bool | None:
        """Whether the persistent compilation cache served the training's programs: JAX caches only programs
        that took at least its minimum compile time to build, so any such compile means a miss (None: no
        compilation seen yet)."""
        if self.counter is None or not self.counter.events:
            return None
        threshold = float(getattr(jax.config, "jax_persistent_cache_min_compile_time_secs", 1.0))
        missed = any(not e.cache_hit and e.seconds >= threshold for e in self.counter.events)
        return not missed and self.counter.cache_loads() > 0

    def emit(self, phase: Phase, steps: int, sps: float | None = None) -> None:
        if self.progress is not None:
            self.progress(ProgressEvent(candidate_id=self.job.candidate_id, phase=phase, steps=steps,
                                        total_steps=self.expected, elapsed_s=self.elapsed(), steps_per_second=sps,
                                        cache_hit=None if phase == "compiling" else self.cache_hit()))

    def on_progress(self, step: int, metrics) -> None:
        step = int(step)
        self.actual_steps = max(self.actual_steps, step)
        if "training/sps" in metrics:
            self.brax_sps = float(metrics["training/sps"])
        if "eval/episode_reward" in metrics:  # brax's evaluator (SAC)
            s = metrics.get(f"eval/episode_{SCORE_2D}")
            self.curve.append(CurvePoint(steps=step, eval_reward=float(metrics["eval/episode_reward"]),
                                         s=None if s is None else float(s), time_s=self.elapsed(),
                                         source="brax_evaluator"))
        self.emit("training", step, self.brax_sps)


def _train_ppo(env, hp: PPOHyperparams, seed: int, recorder: _Recorder, evaluator_factory):
    from brax.training.agents.ppo import train as ppo

    state: dict = {}

    def policy_params_fn(step, make_policy, params):
        # Our own evaluator draws the curve (brax's would be a second compiled program).
        if "evaluator" not in state:
            state["evaluator"] = evaluator_factory(make_policy)
        key = evaluation.evaluation_key(seed, evaluation.KEY_CURVE, len(recorder.curve))
        batch = state["evaluator"].run((params[0], params[1]), key, deterministic=False)
        recorder.curve.append(CurvePoint(steps=int(step), eval_reward=float(batch.sums["reward"].mean()),
                                         s=float(batch.sums[SCORE_2D].mean()), time_s=recorder.elapsed(),
                                         source="d2c_evaluator"))

    make_policy, params, _ = ppo.train(
        environment=env, num_timesteps=hp.num_timesteps, max_devices_per_host=hp.max_devices_per_host,
        num_envs=hp.num_envs, episode_length=hp.episode_length, action_repeat=hp.action_repeat,
        learning_rate=hp.learning_rate, entropy_cost=hp.entropy_cost, discounting=hp.discounting,
        unroll_length=hp.unroll_length, batch_size=hp.batch_size, num_minibatches=hp.num_minibatches,
        num_updates_per_batch=hp.num_updates_per_batch, normalize_observations=hp.normalize_observations,
        reward_scaling=hp.reward_scaling, seed=seed, num_evals=hp.num_evals, run_evals=False,
        progress_fn=recorder.on_progress, policy_params_fn=policy_params_fn)
    return make_policy, params, state.get("evaluator")


def _train_sac(env, hp, seed: int, recorder: _Recorder):
    from brax.training.agents.sac import train as sac

    make_policy, params, _ = sac.train(
        environment=env, num_timesteps=hp.num_timesteps, episode_length=hp.episode_length,
        action_repeat=hp.action_repeat, num_envs=hp.num_envs, num_eval_envs=hp.eval_episodes,
        learning_rate=hp.learning_rate, discounting=hp.discounting, seed=seed, batch_size=hp.batch_size,
        num_evals=hp.num_evals, normalize_observations=hp.normalize_observations,
        max_devices_per_host=hp.max_devices_per_host, reward_scaling=hp.reward_scaling,
        min_replay_size=hp.min_replay_size, max_replay_size=hp.max_replay_size,
        grad_updates_per_step=hp.grad_updates_per_step, progress_fn=recorder.on_progress)
    return make_policy, params, None


def train_candidate(job: TrainingJob, progress: ProgressFn | None = None, *, resume: bool = True,
                    compilation_cache_dir: str | os.PathLike | None = None) -> CandidateResult:
    """Train, evaluate and store one candidate; the returned result is also `artifact_dir/result.json`.

    Raises CandidateRejected (nothing trained, nothing written) for an unusable design, reward or budget.
    With `resume`, a directory that already holds this job's completed result is returned as is.
    """
    wall_start = time.perf_counter()
    task, hp, xml, reward = prepare_inputs(job)
    fingerprint = job.fingerprint()
    if resume and (done := artifacts.completed_result(job.artifact_dir, fingerprint)) is not None:
        return done

    configure_compilation_cache(compilation_cache_dir)
    brax_compat.install()
    env = CoDesignEnv(task, xml, reward.fn)
    _probe(env)

    directory = artifacts.prepare(job.artifact_dir)
    artifacts.atomic_write_text(directory / artifacts.JOB, job.model_dump_json(indent=1))
    artifacts.atomic_write_text(directory / artifacts.DESIGN, xml)
    artifacts.atomic_write_text(directory / artifacts.REWARD, reward.source)

    expected = hp.expected_env_steps()
    recorder = _Recorder(job, expected, progress)
    recorder.emit("compiling", 0)

    def evaluator_factory(make_policy):
        return evaluation.PolicyEvaluator(env, make_policy, hp.eval_episodes, hp.episode_length, hp.action_repeat)

    train_env = brax_compat.keep_metric_keys(env)
    with CompileCounter() as compiled:  # every function brax and our evaluator jit for this candidate
        recorder.counter = compiled
        if hp.algorithm == "ppo":
            make_policy, params, evaluator = _train_ppo(train_env, hp, job.seed, recorder, evaluator_factory)
        else:
            make_policy, params, evaluator = _train_sac(train_env, hp, job.seed, recorder)
        train_time = recorder.elapsed()

        recorder.emit("evaluating", recorder.actual_steps)
        eval_start = time.perf_counter()
        evaluator = evaluator or evaluator_factory(make_policy)
        inference = (params[0], params[1])  # (normaliser, policy): all make_policy reads, and what policy.msgpack holds
        stochastic = evaluator.run(inference, evaluation.evaluation_key(job.seed, evaluation.KEY_STOCHASTIC), False)
        deterministic = evaluator.run(inference, evaluation.evaluation_key(job.seed, evaluation.KEY_DETERMINISTIC),
                                      True)
        summaries = {"stochastic": evaluation.summarize(stochastic),
                     "deterministic": evaluation.summarize(deterministic)}
        eval_time = time.perf_counter() - eval_start

    policy_info = PolicyInfo(file=artifacts.POLICY, algorithm=hp.algorithm, observation_size=task.obs_size,
                             action_size=env.action_size, normalize_observations=hp.normalize_observations,
                             network=policy_io.network_config(hp.algorithm))
    robust = robustness_of(job, xml, hp, policy_info, inference, summaries["stochastic"].s)
    recorder.emit("writing", recorder.actual_steps)
    artifacts.atomic_write_bytes(directory / artifacts.POLICY, policy_io.policy_bytes(params))
    artifacts.atomic_write_json(directory / artifacts.CURVE, [p.model_dump() for p in recorder.curve])
    artifacts.atomic_write_bytes(directory / artifacts.ROLLOUT, rollout_npz(task.name, env, hp, deterministic))

    head = summaries["stochastic"]
    result = CandidateResult(
        candidate_id=job.candidate_id, task=task.name, fingerprint=fingerprint, seed=job.seed, params=job.params,
        xml_sha256=hashlib.sha256(xml.encode()).hexdigest(), reward_sha256=reward.sha256,
        reward_is_stock=reward.is_stock, reward_loaded_as=reward.how, algorithm=hp.algorithm, budget_profile=job.budget.profile, physics=job.physics,
        overrides=dict(job.budget.overrides), hyperparameters=hp.model_dump(),
        steps=StepCounts(requested=hp.num_timesteps, actual=recorder.actual_steps, expected=expected),
        s=head.s, s_std=head.s_std, s_3d=head.s_3d, s_3d_std=head.s_3d_std, evaluation=summaries,
        timing=TimingInfo(wall_time_s=time.perf_counter() - wall_start, train_time_s=train_time,
                          eval_time_s=eval_time,
                          steps_per_second=recorder.actual_steps / train_time if train_time > 0 else 0.0,
                          brax_steps_per_second=recorder.brax_sps, compiles=compiled.compiles(),
                          cache_loads=compiled.cache_loads(), call_id=uuid.uuid4().hex),
        robustness=robust, policy=policy_info,
        artifacts={"result": artifacts.RESULT, "job": artifacts.JOB, "policy": artifacts.POLICY,
                   "curve": artifacts.CURVE, "rollout": artifacts.ROLLOUT, "design": artifacts.DESIGN,
                   "reward": artifacts.REWARD},
        versions=versions(), device=device_info(), created_at=datetime.now(UTC).isoformat(timespec="seconds"))
    artifacts.atomic_write_text(directory / artifacts.RESULT, result.model_dump_json(indent=1))
    recorder.emit("done", recorder.actual_steps)
    return result


def robustness_of(job: TrainingJob, xml: str, hp, policy_info: PolicyInfo, inference, s_nominal: float):
    """The job's robustness evaluation (services/trainer_worker/robustness.py); None when its profile is off."""
    profile = job.robustness_profile()
    if profile is None:
        return None
    from services.trainer_worker.robustness import evaluate_robustness

    return evaluate_robustness(job.task, xml, hp, policy_info, inference, job.seed, s_nominal, profile, job.physics)


def rollout_npz(task_name: str, env: CoDesignEnv, hp, batch: evaluation.EpisodeBatch) -> bytes:
    """rollout.npz (both trainers write it): one deterministic episode for viewers, qpos after reset and after
    every policy step. `env` gives the step time only (dt × action_repeat), so any design of the task serves."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, qpos=batch.first_qpos, counted=batch.first_counted,
                        dt=np.float64(env.dt * hp.action_repeat), task=np.str_(task_name),
                        episode_length=np.int64(int(batch.first_counted.sum()) - 1))
    return buffer.getvalue()
