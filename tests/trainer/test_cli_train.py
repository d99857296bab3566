"""`d2c train`: exit codes, the JSON object, progress on stderr; rejected inputs train nothing."""

from __future__ import annotations

import json
import time

import pytest

from cli.main import main
from services.trainer_worker import artifacts

HEAD = "def compute_reward(obs, action, prev_action, dt, metrics):\n"


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_train_writes_a_scored_candidate_and_reports_progress(cli_ppo_run, ppo_task):
    proc, payload, directory = cli_ppo_run["proc"], cli_ppo_run["json"], cli_ppo_run["dir"]
    assert proc.stdout.count("\n") == 1  # exactly one JSON object on stdout
    assert payload["status"] == "ok" and payload["artifact_dir"] == str(directory)
    result = artifacts.read_result(directory)
    assert payload["result"] == result.model_dump(mode="json")
    assert result.task == ppo_task and result.candidate_id == f"{ppo_task}-seed0" and result.s > 0
    lines = proc.stderr.splitlines()
    progress = [line for line in lines if line.startswith(f"[{ppo_task}-seed0 smoke]")]
    assert any(" training " in line and "steps/s" in line for line in progress)
    assert progress[-1].split()[2] == "done" and f"{result.steps.actual:,}/" in progress[-1]
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_train_again_into_the_same_folder_returns_the_stored_result(cli_ppo_run, ppo_task, trainer_physics, capsys):
    started = time.perf_counter()
    code, out, err = run_cli(capsys, "train", "--task", ppo_task, "--budget", "smoke", "--seed", "0",
                             "--physics", trainer_physics, "--out", str(cli_ppo_run["dir"]))
    assert code == 0 and time.perf_counter() - started < 30
    result = artifacts.read_result(cli_ppo_run["dir"])
    assert f"S = {result.s:.1f}" in out and f"taken {result.steps.actual:,}" in out
    assert f"reused: {cli_ppo_run['dir']}/ already holds this job's result (trained {result.created_at}" in err
    # another seed into the same folder is refused, naming the folder and what differs; nothing is touched
    code, out, err = run_cli(capsys, "train", "--task", ppo_task, "--budget", "smoke", "--seed", "1",
                             "--physics", trainer_physics, "--out", str(cli_ppo_run["dir"]))
    assert code == 1 and f"--out {cli_ppo_run['dir']}: the folder is not empty and holds the result of another " \
                         "job: seed 0 (asked: 1)" in err and "--force" in err
    assert artifacts.read_result(cli_ppo_run["dir"]) == result


def test_invalid_design_exits_2_and_trains_nothing(tmp_path, capsys):
    out = tmp_path / "c"
    code, stdout, err = run_cli(capsys, "train", "--task", "ant", "--budget", "smoke", "--out", str(out), "--json",
                                "--params", "[0.25, 0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.08, 0.08, -0.1]")
    assert code == 2 and "rejected design" in err and "p10" in err and "Traceback" not in err
    payload = json.loads(stdout)
    assert payload["status"] == "rejected" and payload["part"] == "design"
    assert payload["issues"][0]["param"] == "p10"
    assert not out.exists()


def test_wrong_topology_xml_exits_2(tmp_path, capsys):
    from shared.tasks import get_task

    hopper = get_task("hopper")
    xml = tmp_path / "hopper.xml"
    xml.write_text(hopper.design_space.to_xml(hopper.design_space.default))
    code, _, err = run_cli(capsys, "train", "--task", "ant", "--xml", str(xml), "--out", str(tmp_path / "c"))
    assert code == 2 and "[rule topology]" in err and not (tmp_path / "c").exists()


def test_rejected_reward_exits_2_with_the_checker_s_reason(tmp_path, capsys):
    reward = tmp_path / "reward.py"
    reward.write_text(HEAD + "    import os\n    return 0.0\n")
    code, _, err = run_cli(capsys, "train", "--task", "ant", "--reward", str(reward), "--out", str(tmp_path / "c"))
    assert code == 2 and "rejected reward" in err and "import os" in err
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["--params", "[1, 2"], "--params is not valid JSON"),
    (["--set", "num_envs"], "--set expects FIELD=VALUE"),
    (["--set", "num_envs=many"], "is not JSON"),
    (["--set", "unroll_lenght=4"], "unknown hyperparameter 'unroll_lenght'"),
    (["--set", "num_envs=24"], "must be a multiple of num_envs = 24"),
    (["--xml", "/nonexistent/robot.xml"], "--xml /nonexistent/robot.xml: cannot read it"),
    (["--reward", "/nonexistent/reward.py"], "--reward /nonexistent/reward.py: cannot read it"),
    (["--seed", "-3"], "seed"),
])
def test_usage_errors_exit_1_in_one_line(tmp_path, capsys, argv, fragment):
    code, out, err = run_cli(capsys, "train", "--task", "ant", "--budget", "smoke", "--out", str(tmp_path / "c"),
                             *argv)
    assert code == 1 and out == "" and fragment in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_a_folder_of_another_job_is_refused_unless_forced(tmp_path, capsys):
    from services.trainer_worker.hyperparams import Budget
    from services.trainer_worker.job import TrainingJob

    folder = tmp_path / "c"
    folder.mkdir()
    other = TrainingJob(candidate_id="ant-seed3", task="ant", params=[0.25, 0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.08, 0.08,
                                                                     0.08], budget=Budget(profile="smoke"), seed=3,
                        artifact_dir=str(folder))
    (folder / artifacts.JOB).write_text(other.model_dump_json())
    reward = tmp_path / "reward.py"
    reward.write_text(HEAD + "    import os\n    return 0.0\n")
    argv = ["train", "--task", "ant", "--budget", "smoke", "--seed", "0", "--out", str(folder), "--reward", str(reward)]
    code, out, err = run_cli(capsys, *argv)
    assert code == 1 and out == "" and len(err.strip().splitlines()) == 1
    assert f"--out {folder}: the folder is not empty and holds the unfinished files of another job: seed 3 (asked: 0)" \
           in err and "reward 'stock' (asked: " in err and "id 'ant-seed3' (asked: 'ant-seed0')" in err
    # --force passes the folder check: the next refusal is the reward checker's (exit 2), nothing trained
    code, _, err = run_cli(capsys, *argv, "--force")
    assert code == 2 and "rejected reward" in err and "import os" in err
    assert (folder / artifacts.JOB).read_text() == other.model_dump_json()

    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("mine")
    code, _, err = run_cli(capsys, "train", "--task", "ant", "--budget", "smoke", "--out", str(tmp_path / "notes"))
    assert code == 1 and "holds files of no d2c training (todo.txt)" in err


def test_unknown_task_and_missing_out_exit_1(capsys):
    assert run_cli(capsys, "train", "--task", "crab", "--out", "x")[0] == 1
    assert run_cli(capsys, "train", "--task", "ant")[0] == 1
