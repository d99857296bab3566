"""The stable `d2c` command line: exit codes and JSON shapes that scripts depend on."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cli.main import main

ANT_DEFAULT = "[0.25, 0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.08, 0.08, 0.08]"


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_tasks_json_lists_every_task_with_schema_and_default(capsys):
    code, out, _ = run_cli(capsys, "tasks", "--json")
    assert code == 0
    tasks = {t["name"]: t for t in json.loads(out)["tasks"]}
    assert set(tasks) == {"ant", "half_cheetah", "hopper", "swimmer", "walker2d"}
    assert len(tasks["ant"]["parameters"]) == 10 and tasks["ant"]["default"][0] == 0.25
    assert {"name", "meaning", "unit", "low", "high"} <= set(tasks["ant"]["parameters"][0])


def test_validate_valid_and_invalid_designs(capsys):
    assert run_cli(capsys, "design", "validate", "--task", "ant", "--params", ANT_DEFAULT, "--json")[:2] == \
        (0, '{"valid": true, "errors": []}\n')
    code, out, _ = run_cli(capsys, "design", "validate", "--task", "ant", "--json",
                           "--params", "[0.25, 0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.08, 0.08, -0.1]")
    report = json.loads(out)
    assert code == 2 and report["valid"] is False
    assert report["errors"][0] == {"param": "p10", "value": -0.1, "rule": "bounds",
                                   "message": report["errors"][0]["message"]}
    assert "p10" in report["errors"][0]["message"]


@pytest.mark.parametrize("params", ["[1, 2", '{"p1": 1}', '"0.25"', "[1, 2]]", "{" * 30_000,
                                    "[" * 30_000 + "]" * 29_999])
def test_malformed_params_are_usage_errors_without_traceback(capsys, params):
    code, out, err = run_cli(capsys, "design", "validate", "--task", "ant", "--params", params)
    assert code == 1 and out == ""
    assert len(err.strip().splitlines()) == 1 and "--params" in err and "Traceback" not in err


def _ant_with(first: str) -> str:
    return "[" + first + ", 0.2, 0.2, 0.2, 0.2, 0.4, 0.4, 0.08, 0.08, 0.08]"


@pytest.mark.parametrize("first, rule, shown", [
    ("true", "number", "True"),
    ('"0.25"', "number", "'0.25'"),
    ("null", "number", "None"),
    ("[0.25]", "number", "[0.25]"),
    ("9" * 400, "finite", "an integer of 400 digits"),
    ("-" + "9" * 5000, "number", "an integer of 5,000 digits"),
    ("[" * 30_000 + "]" * 30_000, "number", "nested about 30,000 levels deep"),
    ("1e999", "finite", "inf"),
], ids=["bool", "string", "null", "list", "400-digit", "5000-digit", "30000-deep", "overflowing-float"])
def test_a_json_list_with_bad_items_is_a_rejected_design(capsys, first, rule, shown):
    """Well-formed JSON, bad items: exit 2 naming the parameter and the rule, in one line, never a traceback."""
    code, out, err = run_cli(capsys, "design", "validate", "--task", "ant", "--params", _ant_with(first))
    assert code == 2 and out == "" and "Traceback" not in err
    assert err.startswith("invalid ant design: p1 (") and f"[rule {rule}]" in err and shown in err
    assert len(err.strip().splitlines()) == 1
    code, out, _ = run_cli(capsys, "design", "validate", "--task", "ant", "--params", _ant_with(first), "--json")
    report = json.loads(out)
    assert code == 2 and [(e["param"], e["rule"]) for e in report["errors"]] == [("p1", rule)]
    assert run_cli(capsys, "design", "xml", "--task", "ant", "--params", _ant_with(first))[0] == 2


def test_unknown_task_and_missing_flags_exit_1(capsys):
    code, _, err = run_cli(capsys, "design", "validate", "--task", "crab", "--params", "[]")
    assert code == 1 and "unknown task 'crab'" in err
    assert run_cli(capsys, "design", "validate", "--params", "[]")[0] == 1


@pytest.mark.parametrize("command", [["train", "--task", "swimer", "--out", "never"],
                                     ["run", "--task", "swimer", "--out", "never"],
                                     ["design", "validate", "--task", "swimer", "--params", "[1]"]])
def test_a_misspelt_task_is_refused_before_jax_loads(tmp_path, command):
    """The name is checked against the registry's names, which import nothing heavy (seconds otherwise)."""
    code = ("import sys; from cli.main import main; rc = main(%r); "
            "print(rc, 'jax' in sys.modules, 'mujoco' in sys.modules)") % (command,)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert done.stdout.split() == ["1", "False", "False"], done.stderr
    assert "unknown task 'swimer'; choose one of: ant, half_cheetah, hopper, swimmer, walker2d" in done.stderr
    assert not (tmp_path / "never").exists()


def test_xml_writes_validated_mjcf(tmp_path, capsys):
    out_file = tmp_path / "ant.xml"
    assert run_cli(capsys, "design", "xml", "--task", "ant", "--params", ANT_DEFAULT, "-o", str(out_file))[0] == 0
    text = out_file.read_text()
    assert text.startswith("<mujoco") and 'name="init"' in text
    assert run_cli(capsys, "design", "xml", "--task", "ant", "--params", "[1]")[0] == 2


def test_render_writes_a_picture_of_the_robot(tmp_path):
    # A separate process: MuJoCo binds its GL backend once per process.
    png = tmp_path / "ant.png"
    proc = subprocess.run([sys.executable, "-m", "cli.main", "design", "render", "--task", "ant", "--params",
                           ANT_DEFAULT, "-o", str(png), "--width", "160", "--height", "120"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    from PIL import Image

    image = Image.open(png)
    assert image.size == (160, 120)
    pixels = [tuple(int(c) for c in px) for px in np.asarray(image.convert("RGB")).reshape(-1, 3)]
    # The brown robot body is in the picture, not only floor and sky.
    assert sum(1 for r, g, b in pixels if r > g > b and r - b > 40) > 100
