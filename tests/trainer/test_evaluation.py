"""The evaluation protocol: the summary's arithmetic, and a stored policy re-evaluated to the same numbers."""

from __future__ import annotations

import numpy as np
import pytest

from services.trainer_worker import evaluation


def _batch(**overrides) -> evaluation.EpisodeBatch:
    fields = dict(
        sums={"distance_2d": np.array([10.0, 30.0]), "distance_3d": np.array([12.0, 36.0]),
              "forward_velocity": np.array([2.0, 8.0]), "control_energy": np.array([1.0, 3.0]),
              "uprightness": np.array([5.0, 4.0]), "reward": np.array([4.0, 8.0]),
              "reward/forward": np.array([1.0, 3.0]), "reward/nonfinite": np.array([0.0, 2.0])},
        length=np.array([10.0, 5.0]), fell=np.array([0.0, 1.0]),
        start_xy=np.zeros((2, 2)), end_xy=np.array([[3.0, 4.0], [-1.0, 0.0]]),
        first_qpos=np.zeros((11, 3), np.float32), first_counted=np.ones(11, bool), deterministic=False, max_steps=10)
    fields.update(overrides)
    return evaluation.EpisodeBatch(**fields)


def test_summary_means_are_over_episodes():
    s = evaluation.summarize(_batch())
    assert (s.s, s.s_std, s.s_3d, s.s_3d_std) == (20.0, 10.0, 24.0, 12.0)
    assert (s.episode_return, s.episode_length, s.fall_rate, s.episodes) == (6.0, 7.5, 0.5, 2)
    assert s.forward_velocity == pytest.approx((2.0 / 10 + 8.0 / 5) / 2)  # per-step mean, then over episodes
    assert s.uprightness == pytest.approx((5.0 / 10 + 4.0 / 5) / 2)
    assert (s.displacement, s.forward_displacement) == (3.0, 1.0)  # |(3, 4)| = 5 and |(-1, 0)| = 1
    assert s.control_energy == 2.0 and s.energy_per_metre == pytest.approx(2.0 / 3.0)
    assert s.reward_components == {"forward": 2.0} and s.nonfinite_reward_steps == 1.0


def test_energy_per_metre_is_undefined_for_a_robot_that_stays_put():
    s = evaluation.summarize(_batch(end_xy=np.full((2, 2), 0.001)))
    assert s.energy_per_metre is None and s.displacement < evaluation.MIN_DISPLACEMENT_FOR_EFFICIENCY


def test_evaluation_keys_are_derived_from_the_seed():
    import jax

    a = evaluation.evaluation_key(7, evaluation.KEY_STOCHASTIC)
    assert (np.asarray(jax.random.key_data(a)) == np.asarray(jax.random.key_data(
        evaluation.evaluation_key(7, evaluation.KEY_STOCHASTIC)))).all()
    assert not (np.asarray(a) == np.asarray(evaluation.evaluation_key(7, evaluation.KEY_DETERMINISTIC))).all()
    assert not (np.asarray(a) == np.asarray(evaluation.evaluation_key(8, evaluation.KEY_STOCHASTIC))).all()


@pytest.mark.slow
def test_the_stored_policy_reevaluates_to_the_recorded_scores_and_rollout(cli_ppo_run):
    """policy.msgpack + the recorded seed reproduce result.json's S exactly, in another process."""
    from services.trainer_worker import artifacts, policy_io
    from shared.envs import CoDesignEnv
    from shared.tasks import get_task

    directory = cli_ppo_run["dir"]
    result = artifacts.read_result(directory)
    hp = result.hyperparameters
    env = CoDesignEnv(get_task(result.task), (directory / artifacts.DESIGN).read_text())
    make_policy, params = policy_io.load_policy(directory / artifacts.POLICY, result.policy)
    evaluator = evaluation.PolicyEvaluator(env, make_policy, hp["eval_episodes"], hp["episode_length"],
                                           hp["action_repeat"])
    stochastic = evaluation.summarize(evaluator.run(params, evaluation.evaluation_key(
        result.seed, evaluation.KEY_STOCHASTIC), deterministic=False))
    assert stochastic == result.evaluation["stochastic"]
    det_batch = evaluator.run(params, evaluation.evaluation_key(result.seed, evaluation.KEY_DETERMINISTIC), True)
    assert evaluation.summarize(det_batch) == result.evaluation["deterministic"]

    rollout = np.load(directory / artifacts.ROLLOUT)
    np.testing.assert_array_equal(rollout["qpos"], det_batch.first_qpos)
    assert rollout["qpos"].shape == (hp["episode_length"] + 1, env.sys.nq)
    assert float(rollout["dt"]) == pytest.approx(env.dt)
    # The episode ends where the first episode stopped counting; the reset state always counts.
    assert rollout["counted"][0] and int(rollout["episode_length"]) == int(rollout["counted"].sum()) - 1
