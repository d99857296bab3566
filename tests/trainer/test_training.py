"""Smoke-budget training with PPO (through the CLI) and SAC (in-process): results, curve, artifacts, resume."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from services.trainer_worker import artifacts
from services.trainer_worker.hyperparams import SMOKE
from services.trainer_worker.result import CandidateResult, CurvePoint

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=["ppo", "sac"])
def run(request, cli_ppo_run, sac_run):
    """(algorithm, result, artifact dir) for each of the two smoke runs."""
    if request.param == "ppo":
        return "ppo", artifacts.read_result(cli_ppo_run["dir"]), cli_ppo_run["dir"]
    return "sac", sac_run["result"], sac_run["dir"]


def test_result_records_the_budget_and_the_steps_taken(run):
    algorithm, result, _ = run
    hp = SMOKE[result.task]
    assert result.algorithm == algorithm == hp.algorithm
    assert result.budget_profile == "smoke" and result.hyperparameters == hp.model_dump()
    assert result.steps.requested == hp.num_timesteps
    assert result.steps.actual == result.steps.expected == hp.expected_env_steps()
    assert result.seed == 0 and result.reward_is_stock and result.reward_loaded_as == "shipped"


def test_scores_and_metrics_are_finite_and_consistent(run):
    _, result, _ = run
    hp = SMOKE[result.task]
    for mode, summary in result.evaluation.items():
        assert summary.deterministic == (mode == "deterministic")
        assert summary.episodes == hp.eval_episodes and summary.max_steps == hp.episode_length
        assert 0 < summary.episode_length <= hp.episode_length and 0.0 <= summary.fall_rate <= 1.0
        assert summary.s > 0 and summary.s_3d >= summary.s  # S_3d adds height to the same distances
        for value in (summary.s_std, summary.forward_velocity, summary.control_energy, summary.uprightness,
                      summary.episode_return, *summary.reward_components.values()):
            assert math.isfinite(value)
        assert set(summary.reward_components) == {"forward", "healthy", "ctrl"}  # the stock program's components
        assert summary.reward_components["healthy"] == pytest.approx(summary.episode_length)  # 1.0 per step
    assert (result.s, result.s_std, result.s_3d) == (result.evaluation["stochastic"].s,
                                                    result.evaluation["stochastic"].s_std,
                                                    result.evaluation["stochastic"].s_3d)


def test_training_curve_has_one_point_per_eval(run):
    algorithm, result, directory = run
    curve = artifacts.read_curve(directory)
    hp = SMOKE[result.task]
    assert len(curve) == hp.num_evals
    assert [p.steps for p in curve][0] == 0 and curve[-1].steps == result.steps.actual
    assert all(a.steps < b.steps and a.time_s <= b.time_s for a, b in zip(curve, curve[1:], strict=False))
    assert all(isinstance(p, CurvePoint) and p.s is not None and p.s > 0 for p in curve)
    assert {p.source for p in curve} == {"d2c_evaluator" if algorithm == "ppo" else "brax_evaluator"}


def test_artifacts_are_complete_and_result_json_is_last(run):
    _, result, directory = run
    names = {p.name for p in directory.iterdir()}
    assert names == set(result.artifacts.values())  # no temporaries left behind
    result_mtime = (directory / artifacts.RESULT).stat().st_mtime_ns
    assert all((directory / n).stat().st_mtime_ns <= result_mtime for n in names)
    assert CandidateResult.model_validate_json((directory / artifacts.RESULT).read_text()) == result
    job = json.loads((directory / artifacts.JOB).read_text())
    assert job["task"] == result.task and job["seed"] == 0
    rollout = np.load(directory / artifacts.ROLLOUT)
    assert rollout["qpos"].shape[0] == SMOKE[result.task].episode_length + 1 and np.isfinite(rollout["qpos"]).all()
    assert result.versions["jax"] and result.versions["brax"] == "0.14.2" and result.versions["mujoco"]
    assert result.device["platform"] == "cpu" and result.timing.wall_time_s > result.timing.train_time_s > 0
    assert result.timing.steps_per_second > 0 and result.timing.brax_steps_per_second > 0


def test_stored_policy_acts_like_the_trained_one(run):
    import jax

    from services.trainer_worker.policy_io import load_inference_fn
    from shared.tasks import get_task

    _, result, directory = run
    policy = load_inference_fn(directory, deterministic=True)
    obs = jax.numpy.linspace(-0.5, 0.5, get_task(result.task).obs_size)
    action = np.asarray(policy(obs, jax.random.PRNGKey(0)))
    assert action.shape == (result.policy.action_size,) and np.all(np.abs(action) <= 1.0)


def test_progress_events_arrive_in_order(sac_run):
    events = sac_run["events"]
    phases = [e.phase for e in events]
    assert phases[0] == "compiling" and phases[-3:] == ["evaluating", "writing", "done"]
    training = [e for e in events if e.phase == "training"]
    assert [e.steps for e in training] == sorted(e.steps for e in training)
    assert training[-1].steps == sac_run["result"].steps.actual == events[-1].total_steps
    assert training[-1].steps_per_second > 0
    # whether the persistent cache served the programs is known once they are built, never while compiling
    timing = sac_run["result"].timing
    assert events[0].cache_hit is None and isinstance(events[-1].cache_hit, bool)
    if timing.cache_loads == 0:
        assert {e.cache_hit for e in events[1:]} == {False}


def test_a_completed_directory_is_returned_without_training_again(sac_run):
    from services.trainer_worker.training import train_candidate

    started = time.perf_counter()
    again = train_candidate(sac_run["job"])
    assert again == sac_run["result"] and time.perf_counter() - started < 30
