"""`d2c experiment run/show/list` in process, with the formula trainer through D2C_TRAINER_FACTORY."""

from __future__ import annotations

import json
from collections import Counter

import pytest

from cli.main import main
from services.orchestrator.experiments.results import load_experiment
from services.orchestrator.storage.database import Database

SPEC = """# a small experiment
name = "cli"
tasks = ["swimmer"]
methods = ["d2c", "eureka"]
seeds = [0, 1]
rounds = 1
designs = 2
rewards = 1
budget = "smoke"
repeats = 2
"""


@pytest.fixture
def fake_trainer(monkeypatch, tmp_path):
    log = tmp_path / "trained.log"
    monkeypatch.setenv("D2C_TRAINER_FACTORY", "experiment_fakes:make_trainer")
    monkeypatch.setenv("D2C_TEST_TRAIN_LOG", str(log))
    monkeypatch.delenv("D2C_TEST_FAIL_AFTER", raising=False)
    return log


def _run(tmp_path, *extra: str) -> int:
    return main(["experiment", "run", *extra, "--out", str(tmp_path / "out"), "--no-dry-run"])


def test_run_show_and_list(tmp_path, capsys, fake_trainer):
    (tmp_path / "e.toml").write_text(SPEC)
    assert _run(tmp_path, str(tmp_path / "e.toml"), "--id", "e1") == 0
    captured = capsys.readouterr()
    assert "e.toml: methods: added default" in captured.err
    assert "trainer custom (experiment_fakes:make_trainer)" in captured.err
    for heading in ("Search phase", "Final evaluation", "Cross-over", "Δ_int(swimmer) =", "Tests: d2c vs each method"):
        assert heading in captured.out
    db = Database(tmp_path / "out" / "d2c.sqlite")
    results = load_experiment(db, "e1")
    db.dispose()
    d2c0 = results.search("swimmer", "d2c", 0)
    assert f"{d2c0.best_s:.0f} ({d2c0.normalised:.2f}x)" in captured.out
    assert f"Δ_int(swimmer) = {results.delta_int('swimmer'):.0f}" in captured.out

    assert main(["experiment", "show", "e1", "--out", str(tmp_path / "out"), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["delta_int"] == {"swimmer": results.delta_int("swimmer")}
    assert shown["normalised"]["swimmer"]["d2c"]["scores"] == results.normalised_scores("swimmer", "d2c")
    assert shown["normalised"]["swimmer"]["default"]["mean"] == 1.0
    (test,) = shown["comparisons"]
    assert test["method"] == "eureka" and test["p"] == results.comparisons("swimmer")[0]["p"]
    assert shown["results"]["experiment_id"] == "e1" and len(shown["results"]["crossover"]) == 4

    assert main(["experiment", "show", "e1", "--db", str(tmp_path / "out" / "d2c.sqlite")]) == 0
    assert "Cross-over" in capsys.readouterr().out
    assert main(["experiment", "list", "--out", str(tmp_path / "out"), "--json"]) == 0
    (listed,) = json.loads(capsys.readouterr().out)
    assert listed["id"] == "e1" and listed["state"] == "succeeded" and listed["searches_done"] == 6
    assert main(["experiment", "list", "--out", str(tmp_path / "out")]) == 0
    assert "e1" in capsys.readouterr().out


def test_an_interrupted_cli_run_resumes_from_the_database(tmp_path, capsys, fake_trainer, monkeypatch):
    (tmp_path / "e.toml").write_text(SPEC)
    monkeypatch.setenv("D2C_TEST_FAIL_AFTER", "4")
    assert _run(tmp_path, str(tmp_path / "e.toml"), "--id", "e2") == 1
    err = capsys.readouterr().err
    assert "experiment e2 stopped: search e2.swimmer.d2c.s1 failed: TrainerLost" in err
    assert "rerun with --resume e2 to continue" in err
    monkeypatch.delenv("D2C_TEST_FAIL_AFTER")
    assert _run(tmp_path, "--resume", "e2") == 0  # the stored spec; no file needed
    assert "search e2.swimmer.default.s0: stored, skipped" in capsys.readouterr().err
    trained = Counter(fake_trainer.read_text().split())
    db = Database(tmp_path / "out" / "d2c.sqlite")
    results = load_experiment(db, "e2")
    db.dispose()
    retrained = {cid for r in results.final + results.crossover for cid in r.candidate_ids}
    assert max(trained.values()) == 1  # nothing trained twice
    assert set(trained) == {c for c in trained if "-r1-" in c or c.endswith("-default")} | retrained
    assert len(trained) == sum(s.candidates for s in results.searches) + len(retrained)
    assert _run(tmp_path, "--resume", "e2") == 0 and Counter(fake_trainer.read_text().split()) == trained


def test_usage_errors_exit_1_with_one_line(tmp_path, capsys, fake_trainer):
    (tmp_path / "bad.toml").write_text('name = "x"\ntasks = ["swimmer"]\nrepeats = 0\n')
    assert _run(tmp_path, str(tmp_path / "bad.toml")) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"d2c experiment: {tmp_path / 'bad.toml'}: repeats: Input should be greater than or equal to 1 "
                   "(got 0)"]
    assert not (tmp_path / "out").exists()  # refused: no empty database (or folder) left behind
    assert _run(tmp_path, "--resume", "nope") == 1
    assert "--resume 'nope': there is no run database at" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert main(["experiment", "list", "--out", str(tmp_path / "out")]) == 0  # creates the (empty) database
    capsys.readouterr()
    assert _run(tmp_path, "--resume", "nope") == 1
    assert "--resume 'nope': no such experiment" in capsys.readouterr().err
    assert (tmp_path / "out" / "d2c.sqlite").is_file()  # an existing database stays
    (tmp_path / "e.toml").write_text(SPEC)
    assert _run(tmp_path, str(tmp_path / "e.toml"), "--id", "has.dot") == 1
    assert "--id: experiment id 'has.dot' must be 1 to 24" in capsys.readouterr().err
    assert _run(tmp_path, str(tmp_path / "e.toml"), "--id", "a", "--resume", "a") == 1
    assert _run(tmp_path) == 1
    assert "give a SPEC_FILE" in capsys.readouterr().err
    assert main(["experiment", "show", "nope", "--out", str(tmp_path / "out")]) == 1
    assert "no experiment with id 'nope'" in capsys.readouterr().err
    assert main(["experiment", "list", "--db", "mysql://x/y"]) == 1
    assert "--db: database URL scheme 'mysql'" in capsys.readouterr().err
