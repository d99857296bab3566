"""The job model, its fingerprint, and the artifact directory's atomic-write rules."""

from __future__ import annotations

import hashlib
import json
import os
import stat

import pytest
from pydantic import ValidationError

from services.trainer_worker import artifacts
from services.trainer_worker.hyperparams import Budget
from services.trainer_worker.job import TrainingJob
from shared.rewards.report import CheckReport, Kind, Stage

ANT = [0.25, 0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.08, 0.08, 0.08]


def job(**fields) -> TrainingJob:
    return TrainingJob(**{"candidate_id": "c1", "task": "ant", "params": ANT, "artifact_dir": "/tmp/x",
                          "budget": Budget(profile="smoke"), **fields})


def test_design_is_exactly_one_of_params_or_xml():
    with pytest.raises(ValidationError, match="exactly one of `params`"):
        job(params=None)
    with pytest.raises(ValidationError, match="got both"):
        job(xml="<mujoco/>")
    assert job(params=None, xml="<mujoco/>").xml == "<mujoco/>"


@pytest.mark.parametrize("fields, fragment", [
    ({"candidate_id": "../escape"}, "candidate_id"),
    ({"seed": -1}, "seed"),
    ({"params": [0.25, float("nan")]}, "params item 2 must be finite"),
    ({"unknown": 1}, "unknown"),
])
def test_invalid_jobs_name_the_field(fields, fragment):
    with pytest.raises(ValidationError) as err:
        job(**fields)
    assert fragment in str(err.value)


def test_fingerprint_covers_what_changes_the_result_only():
    base = job().fingerprint()
    assert job(candidate_id="other", artifact_dir="/elsewhere", timeout_s=5).fingerprint() == base
    assert job(seed=1).fingerprint() != base
    assert job(reward_source="def compute_reward(obs, action, prev_action, dt, metrics):\n    return 0.0\n"
               ).fingerprint() != base
    assert job(budget=Budget(profile="smoke", overrides={"num_timesteps": 4096})).fingerprint() != base
    # The same hyperparameters reached two ways are the same job.
    assert job(budget=Budget(profile="smoke", overrides={"num_envs": 16})).fingerprint() == base


def test_reward_report_must_be_for_this_source_and_task():
    source = "def compute_reward(obs, action, prev_action, dt, metrics):\n    return 0.0\n"
    digest = hashlib.sha256(source.encode()).hexdigest()
    report = CheckReport(ok=True, stage=Stage.DRY_RUN, kind=Kind.PASSED, message="ok", sha256=digest, task="ant")
    assert job(reward_source=source, reward_report=report).reward_report == report
    with pytest.raises(ValidationError, match="reward_report is for other code"):
        job(reward_source=source + "\n", reward_report=report)
    with pytest.raises(ValidationError, match="task hopper"):
        job(task="hopper", params=[1.45, 1.05, 0.6, 0.1, 0.26, -0.13, 0.05, 0.05, 0.04, 0.06],
            reward_source=source, reward_report=report)


def test_job_round_trips_through_json():
    j = job(seed=3, timeout_s=60)
    assert TrainingJob.model_validate_json(j.model_dump_json()) == j


def test_atomic_write_leaves_whole_files_and_no_temporaries(tmp_path):
    path = artifacts.atomic_write_json(tmp_path / "sub" / "a.json", {"x": 1})
    assert json.loads(path.read_text()) == {"x": 1}
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o666 & ~umask  # an ordinary file, not mkstemp's 0600
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.json"]


def test_a_failed_write_leaves_neither_file_nor_temporary(tmp_path):
    with pytest.raises(ValueError):
        artifacts.atomic_write_json(tmp_path / "b.json", {"x": float("nan")})  # NaN is refused while serialising
    with pytest.raises(TypeError):
        artifacts.atomic_write_bytes(tmp_path / "c.bin", "not bytes")  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


def test_prepare_removes_a_stale_marker_and_leftover_temporaries(tmp_path):
    (tmp_path / artifacts.RESULT).write_text("{}")
    (tmp_path / ".policy.msgpack.abc.tmp").write_bytes(b"half")
    (tmp_path / artifacts.DESIGN).write_text("<mujoco/>")
    artifacts.prepare(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [artifacts.DESIGN]


def test_incomplete_or_foreign_directories_are_not_complete(tmp_path):
    assert artifacts.read_result(tmp_path) is None
    (tmp_path / artifacts.RESULT).write_text('{"schema_version": 1, "candidate_id": "c1"')  # torn / partial
    assert artifacts.read_result(tmp_path) is None
    assert artifacts.completed_result(tmp_path, "f" * 64) is None
