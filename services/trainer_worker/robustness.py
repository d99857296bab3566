"""The robustness evaluation: a trained policy on M perturbed models of its design, in one batched program.

Both trainers call `evaluate_robustness` after training (training.train_candidate and the batched
runner), before result.json is written. The protocol is the evaluation protocol's
(services/trainer_worker/evaluation.py: N episodes, the stochastic policy of the headline S) run on
each of the profile's M perturbed models (shared/robustness.py) at once: `vmap` over the stacked
perturbed systems, the technique of Brax's DomainRandomizationVmapWrapper and of the batched
trainer's stacking (batched/stacking.py).

S does not depend on the reward, so the evaluation environment is the task's template environment
(stock reward) with the candidate's perturbed model and initial pose swapped in: the compiled
program depends only on (task, evaluation budget, network, profile), not on the design or the
reward, and every candidate of a task reuses it (cached in this process and in JAX's persistent
compilation cache). The design's model is given the template's metadata (stacking.common_structure)
for the same reason.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import shared.quiet_imports  # noqa: F401  (must run before brax and mujoco.mjx are imported)

# isort: split
import jax
import jax.numpy as jp
import numpy as np

from services.trainer_worker import evaluation, policy_io
from services.trainer_worker.batched.candidate_env import template_env
from services.trainer_worker.batched.stacking import common_structure, initial_pose, load_system
from services.trainer_worker.result import PolicyInfo, RobustnessSummary
from shared.envs.codesign_env import SCORE_2D
from shared.physics import DEFAULT_PHYSICS
from shared.robustness import NoisyObservations, PerturbationProfile, draw, perturbed_systems

KEY_ROBUSTNESS = 4  # evaluation.evaluation_key purpose (1-3 are the curve and the two final runs)
PERCENTILE = 10


@dataclass(frozen=True)
class _ProgramKey:
    task: str
    physics: str
    episodes: int
    episode_length: int
    action_repeat: int
    policy: str  # the PolicyInfo's network description (JSON)
    obs_noise: float
    models: int


_EXECUTABLES: dict[tuple, Any] = {}


def _executable(task_name: str, hp, info: PolicyInfo, obs_noise: float, episodes: int, args,
                physics: str = DEFAULT_PHYSICS) -> tuple[Any, float]:
    """(the compiled `run(perturbed_sys, init_q, params, keys) -> (S sums, fell)` of (M, N) episodes, seconds
    spent compiling it now): one executable per program key and argument structure, kept in this process."""
    models = int(np.shape(args[-1])[0])
    key = _ProgramKey(task=task_name, physics=physics, episodes=episodes, episode_length=hp.episode_length,
                      action_repeat=hp.action_repeat, obs_noise=float(obs_noise), models=models,
                      policy=info.model_dump_json(exclude={"file"}))
    leaves, structure = jax.tree_util.tree_flatten(args)
    cache_key = (key, structure, tuple((np.shape(x), str(x.dtype)) for x in leaves))
    if cache_key in _EXECUTABLES:
        return _EXECUTABLES[cache_key], 0.0
    start = time.perf_counter()
    template = template_env(task_name, physics)
    _, make_policy = policy_io._networks(info)

    def robustness_eval(perturbed, init_q, params, keys):
        def one(sys, k):
            env = NoisyObservations(template.with_model(sys, init_q), obs_noise)
            evaluator = evaluation.PolicyEvaluator(env, make_policy, episodes, hp.episode_length, hp.action_repeat)
            sums, _, fell, *_ = evaluator.build(make_policy)(params, k, jp.asarray(False))
            return sums[SCORE_2D], fell

        return jax.vmap(one)(perturbed, keys)

    _EXECUTABLES[cache_key] = jax.jit(robustness_eval).lower(*args).compile()
    return _EXECUTABLES[cache_key], time.perf_counter() - start


def evaluate_robustness(task_name: str, xml: str, hp, info: PolicyInfo, params, seed: int, s_nominal: float,
                        profile: PerturbationProfile, physics: str = DEFAULT_PHYSICS) -> RobustnessSummary:
    """The candidate's policy `params` ((normaliser, policy), what policy.msgpack holds) on the profile's M
    perturbed models of `xml`; `s_nominal` is its headline S, the denominator of the robustness ratio."""
    start = time.perf_counter()
    template = template_env(task_name, physics)
    system = load_system(xml)
    init_q = initial_pose(system)
    (system,) = common_structure([system], template.sys)
    perturbations = draw(profile, int(system.nbody), int(system.nu))
    stacked = perturbed_systems(system, perturbations)
    keys = jp.stack([evaluation.evaluation_key(seed, KEY_ROBUSTNESS, i) for i in range(perturbations.models)])
    args = (stacked, init_q, params, keys)
    episodes = profile.episodes or hp.eval_episodes
    compiled, compile_s = _executable(task_name, hp, info, perturbations.obs_noise, episodes, args, physics)
    sums, fell = jax.device_get(compiled(stacked, init_q, params, keys))
    return summarize(profile, np.asarray(sums, np.float64), np.asarray(fell, np.float64), s_nominal,
                     [perturbations.describe(i) for i in range(perturbations.models)],
                     eval_time_s=time.perf_counter() - start, compile_s=compile_s)


def summarize(profile: PerturbationProfile, s_sums: np.ndarray, fell: np.ndarray, s_nominal: float,
              perturbations: list[dict[str, float]], *, eval_time_s: float, compile_s: float) -> RobustnessSummary:
    """(M, N) per-episode S sums and falls → the recorded figures (docs/evaluation.md "Robustness")."""
    s = s_sums.mean(axis=1)
    p10 = float(np.percentile(s, PERCENTILE))
    return RobustnessSummary(
        profile=profile.key, models=int(s.shape[0]), episodes=int(s_sums.shape[1]), s_nominal=float(s_nominal),
        s_perturbed=[float(x) for x in s], fall_rate_perturbed=[float(x) for x in fell.mean(axis=1)],
        s_mean=float(s.mean()), s_p10=p10, robustness=p10 / s_nominal if s_nominal > 0 else None,
        perturbations=perturbations, eval_time_s=eval_time_s, compile_s=compile_s)
