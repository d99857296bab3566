"""The perturbation profiles (shared/robustness.py): deterministic draws, bounds, resolution, application."""

import numpy as np
import pytest

from shared.robustness import (
    PROFILES,
    NoisyObservations,
    PerturbationProfile,
    ProfileError,
    draw,
    perturbed_systems,
    profile_for,
)


def test_the_draw_is_deterministic_for_a_seed_and_changes_with_it():
    profile = profile_for("hopper", "default")
    a, b = draw(profile, nbody=5, nu=3), draw(profile, nbody=5, nu=3)
    for field in ("friction", "mass", "gear"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    other = draw(profile, nbody=5, nu=3, seed=1)
    assert not np.array_equal(a.friction, other.friction)
    # Pinned values: a change of numpy's generator or of the seeding would silently change every result.
    np.testing.assert_allclose(a.friction[:3], [0.6019478, 0.9220378, 0.8425561], rtol=1e-6)


def test_the_draw_respects_the_profile_ranges_and_shapes():
    profile = PerturbationProfile(name="t", version=3, models=64, friction=(0.5, 1.5), mass=(0.8, 1.2),
                                  gear=(0.9, 1.0), obs_noise=0.02)
    p = draw(profile, nbody=9, nu=8)
    assert p.friction.shape == (64,) and p.mass.shape == (64, 9) and p.gear.shape == (64, 8)
    assert 0.5 <= p.friction.min() and p.friction.max() <= 1.5
    assert 0.8 <= p.mass.min() and p.mass.max() <= 1.2
    assert 0.9 <= p.gear.min() and p.gear.max() <= 1.0
    assert p.obs_noise == 0.02 and profile.key == "t@3"


def test_profiles_resolve_by_name_and_bad_names_are_refused():
    assert profile_for("ant", "default") is PROFILES["ant"]["dr-default"]
    assert profile_for("ant", "off") is None
    assert profile_for("ant", "dr-mild").friction == (0.8, 1.2)
    with pytest.raises(ProfileError, match="unknown perturbation profile 'wild' for task ant"):
        profile_for("ant", "wild")
    with pytest.raises(ProfileError, match="mass range"):
        PerturbationProfile(name="bad", version=1, mass=(1.2, 0.8))
    with pytest.raises(ProfileError, match="models = 0"):
        PerturbationProfile(name="bad", version=1, models=0)


def test_a_job_and_a_run_name_their_profile_or_are_refused():
    from pydantic import ValidationError

    from services.orchestrator.engine.spec import RunSpec
    from services.trainer_worker.job import TrainingJob

    job = TrainingJob(candidate_id="c", task="hopper", params=None, xml="<mujoco/>", artifact_dir="/tmp/x")
    assert job.robustness_profile() is None  # off unless asked for: a bare job trains as before
    on = job.model_copy(update={"robustness": "default"})
    assert on.fingerprint() != job.fingerprint()
    with pytest.raises(ValidationError, match="unknown perturbation profile 'nope'"):
        TrainingJob(candidate_id="c", task="hopper", xml="<mujoco/>", artifact_dir="/tmp/x", robustness="nope")
    assert RunSpec(task="hopper").robustness == "default"
    with pytest.raises(ValidationError, match="select = pareto needs the robustness evaluation"):
        RunSpec(task="hopper", select="pareto", robustness="off")
    with pytest.raises(ValidationError, match="select"):
        RunSpec(task="hopper", select="fastest")


def test_perturbed_systems_scale_the_model_and_recompute_subtree_masses():
    from services.trainer_worker.batched.candidate_env import template_env

    sys = template_env("hopper").sys
    p = draw(profile_for("hopper", "default"), int(sys.nbody), int(sys.nu))
    stacked = perturbed_systems(sys, p)
    m = 2
    np.testing.assert_allclose(stacked.geom_friction[m], np.asarray(sys.geom_friction) * p.friction[m], rtol=1e-6)
    np.testing.assert_allclose(stacked.body_mass[m], np.asarray(sys.body_mass) * p.mass[m], rtol=1e-6)
    np.testing.assert_allclose(stacked.actuator_gear[m], np.asarray(sys.actuator_gear) * p.gear[m][:, None],
                               rtol=1e-6)
    # The world body's subtree holds every body (a chain for the hopper: torso, thigh, leg, foot).
    np.testing.assert_allclose(stacked.body_subtreemass[m][0], float(np.sum(stacked.body_mass[m])), rtol=1e-5)
    np.testing.assert_allclose(stacked.body_subtreemass[m][-1], stacked.body_mass[m][-1], rtol=1e-6)


def test_noisy_observations_add_noise_of_the_profile_std_and_leave_the_state_alone():
    import jax
    import jax.numpy as jp
    from brax.envs.base import State

    class Constant:  # observations are always zero; the step counts in the pipeline state
        def reset(self, rng):
            return State(pipeline_state=jp.zeros(()), obs=jp.zeros(4096), reward=jp.zeros(()), done=jp.zeros(()),
                         metrics={}, info={})

        def step(self, state, action):
            return state.replace(pipeline_state=state.pipeline_state + 1, obs=jp.zeros(4096))

    noisy = NoisyObservations(Constant(), 0.5)
    first = noisy.reset(jax.random.PRNGKey(3))
    second = noisy.step(first, None)
    assert 0.47 < float(first.obs.std()) < 0.53 and abs(float(first.obs.mean())) < 0.05
    assert not np.array_equal(np.asarray(first.obs), np.asarray(second.obs))  # fresh noise every step
    assert int(second.pipeline_state) == 1  # the wrapped environment's own state goes on as before
    again = noisy.step(noisy.reset(jax.random.PRNGKey(3)), None)
    np.testing.assert_array_equal(np.asarray(again.obs), np.asarray(second.obs))  # a function of the reset key


def test_d2c_run_takes_select_and_robustness_and_names_a_bad_combination():
    import argparse

    from cli.main import UsageError
    from cli.run import register, spec_from_args

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["run", "--task", "hopper", "--out", "/tmp/x", "--select", "pareto",
                              "--robustness", "dr-mild"])
    spec = spec_from_args(args)
    assert spec.select.value == "pareto" and spec.robustness == "dr-mild"
    bad = parser.parse_args(["run", "--task", "hopper", "--out", "/tmp/x", "--select", "robust", "--robustness", "off"])
    with pytest.raises(UsageError, match="select = robust needs the robustness evaluation"):
        spec_from_args(bad)
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--task", "hopper", "--out", "/tmp/x", "--select", "fastest"])
