"""The physics profile travels from the run's specification to the trainer and into every record."""

from __future__ import annotations

import argparse

import mujoco
import pytest
from pydantic import ValidationError

from cli.main import UsageError
from cli.run import spec_from_args
from services.orchestrator.engine.records import CandidateRecord
from services.orchestrator.engine.spec import RunSpec
from services.trainer_worker.design_input import design_xml
from services.trainer_worker.job import TrainingJob
from shared.physics import DEFAULT_PHYSICS, PHYSICS_PROFILES
from shared.tasks import get_task


def job(**kw) -> TrainingJob:
    return TrainingJob(candidate_id="c0", task="hopper", params=list(get_task("hopper").published_best),
                       artifact_dir="/tmp/unused", **kw)


def test_reference_is_the_default_everywhere():
    assert DEFAULT_PHYSICS == "reference" and PHYSICS_PROFILES == ("reference", "fast")
    assert RunSpec(task="hopper").physics == "reference"
    assert job().physics == "reference"
    assert CandidateRecord(candidate_id="c", round=1, design_index=0, reward_index=0, params=[]).physics == "reference"


def test_an_unknown_profile_is_refused_naming_the_value():
    with pytest.raises(ValidationError, match=r"unknown physics profile 'slow'; choose one of: reference, fast"):
        RunSpec(task="hopper", physics="slow")
    with pytest.raises(ValidationError, match=r"unknown physics profile 'slow'"):
        job(physics="slow")


def test_the_profile_is_part_of_the_jobs_fingerprint():
    assert job().fingerprint() != job(physics="fast").fingerprint()
    assert job(physics="fast").fingerprint() == job(physics="fast").fingerprint()


def test_the_trainer_builds_the_design_under_the_jobs_profile():
    task = get_task("hopper")
    j = job(physics="fast")
    fast = mujoco.MjModel.from_xml_string(design_xml(task, j.params, j.xml, j.physics))
    reference = mujoco.MjModel.from_xml_string(design_xml(task, j.params, j.xml, "reference"))
    assert fast.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER and fast.opt.iterations == 4
    assert reference.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and reference.opt.iterations == 100
    assert list(fast.geom_contype[1:]) == [0, 0, 0, 1] and list(reference.geom_contype[1:]) == [1, 1, 1, 1]


def _args(**kw) -> argparse.Namespace:
    base = dict(task="swimmer", method="d2c", rounds=1, designs=1, rewards=1, budget="smoke", llm="offline", seed=0,
                physics="reference", select="s", robustness="default", schedule="full", eta=2, rungs=2)
    return argparse.Namespace(**{**base, **kw})


def test_d2c_run_passes_the_flag_into_the_spec():
    assert spec_from_args(_args(physics="fast")).physics == "fast"
    with pytest.raises(UsageError, match=r"--physics: .*unknown physics profile 'slow'"):
        spec_from_args(_args(physics="slow"))
