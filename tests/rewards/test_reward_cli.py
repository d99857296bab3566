"""`d2c reward check|show-contract`: exit codes, JSON shape, and one-line usage errors."""

from __future__ import annotations

import json

import pytest

from cli.reward import main
from shared.rewards.contract import SIGNATURE_TEXT, contract_text
from shared.rewards.programs import shipped_source
from shared.tasks import TASK_NAMES, get_task

H = "def compute_reward(obs, action, prev_action, dt, metrics):\n"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_check_passing_program_exits_0_with_a_json_report(tmp_path, capsys, trajectory_env, assert_no_process_left):
    path = tmp_path / "ant_stock.py"
    path.write_text(shipped_source("ant", "stock"))
    code, out, err = run(capsys, "reward", "check", "--task", "ant", str(path), "--json")
    assert code == 0, out + err
    assert out.count("\n") == 1
    report = json.loads(out)
    assert {"ok", "stage", "kind", "message", "line", "hint"} <= set(report)
    assert (report["ok"], report["stage"], report["kind"]) == (True, "dry_run", "passed")
    assert set(report["details"]["components"]) == {"forward", "healthy", "ctrl"}
    assert_no_process_left(report["details"]["child"])


def test_check_rejected_program_exits_2(tmp_path, capsys):
    path = tmp_path / "bad.py"
    path.write_text(H + "    return metrics['speed'], {}\n")
    code, out, _ = run(capsys, "reward", "check", "--task", "ant", str(path), "--json")
    report = json.loads(out)
    assert code == 2
    assert (report["ok"], report["stage"], report["kind"], report["line"]) == \
        (False, "static", "unknown_metrics_key", 2)
    code, out, _ = run(capsys, "reward", "check", "--task", "ant", str(path))
    assert code == 2
    assert out.startswith("Reward program rejected at stage static (unknown_metrics_key), line 2:\n")
    assert "valid keys: forward_reward, healthy_reward" in out


@pytest.mark.parametrize("argv, needle", [
    (["--task", "crab", "{file}"], "unknown task 'crab'"),
    (["--task", "ant", "{missing}"], "cannot read"),
    (["--task", "ant", "{dir}"], "cannot read"),
    (["--task", "ant", "{binary}"], "not UTF-8 text"),
])
def test_usage_errors_exit_1_with_one_line(tmp_path, capsys, argv, needle):
    ok = tmp_path / "ok.py"
    ok.write_text(H + "    return 0.0, {}\n")
    binary = tmp_path / "binary.py"
    binary.write_bytes(b"\xff\xfe\x00def")
    paths = {"file": ok, "missing": tmp_path / "missing.py", "dir": tmp_path, "binary": binary}
    code, out, err = run(capsys, "reward", "check", *[a.format(**paths) for a in argv])
    assert code == 1 and out == ""
    assert len(err.strip().splitlines()) == 1 and needle in err and "Traceback" not in err


@pytest.mark.parametrize("task", TASK_NAMES)
def test_show_contract_prints_what_the_control_agent_sees(capsys, task):
    code, out, _ = run(capsys, "reward", "show-contract", "--task", task)
    t = get_task(task)
    assert code == 0 and out == contract_text(t)
    assert SIGNATURE_TEXT in out
    assert t.observation_layout_text() in out and t.metrics_text() in out
    for spec in t.metric_specs:
        shape = "scalar" if not spec.shape else f"shape {spec.shape}"
        assert f'metrics["{spec.name}"] ({shape}): {spec.meaning}' in out
    assert f"obs: shape ({t.obs_size},)" in out and f"action: shape ({t.action_size},)" in out
    assert f"action[{t.action_size - 1}]: torque on joint" in out
    assert "jp.tanh" in out and "jax.debug" in out


def test_show_contract_unknown_task_exits_1(capsys):
    code, out, err = run(capsys, "reward", "show-contract", "--task", "crab")
    assert code == 1 and out == "" and "unknown task 'crab'" in err
