"""One real experiment on the CPU: offline agents, MJX training with the batched trainer at the smoke budget,
searches, final evaluation and cross-over, then a rerun that trains nothing."""

from __future__ import annotations

import json
import time

import pytest

from cli.main import main
from services.orchestrator.experiments.results import load_experiment
from services.orchestrator.storage.database import Database

SPEC = """name = "e2e"
tasks = ["swimmer"]
methods = ["d2c"]
seeds = [0]
rounds = 1
designs = 1
rewards = 1
budget = "smoke"
repeats = 2
crossover = true
trainer = "batched"
# The perturbed-physics evaluation has its own tests (tests/trainer/test_robustness_eval.py, the shared real
# run); off here, each training is one compile less.
robustness = "off"
# One job per call: each retraining then runs a program the searches compiled (same width, same reward
# table; designs and seeds are traced), so on the CPU the experiment compiles twice, not three times.
max_batch = 1
"""


@pytest.mark.slow
def test_a_real_experiment_end_to_end(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("D2C_TRAINER_FACTORY", raising=False)
    (tmp_path / "e2e.toml").write_text(SPEC)
    out = tmp_path / "out"
    started = time.perf_counter()
    assert main(["experiment", "run", str(tmp_path / "e2e.toml"), "--out", str(out), "--id", "real"]) == 0
    wall = time.perf_counter() - started
    capsys.readouterr()
    db = Database(out / "d2c.sqlite")
    results = load_experiment(db, "real")
    assert results.state == "succeeded"
    for s in results.searches:
        assert s.state == "succeeded" and s.best_s is not None and s.best_s > 0
    assert results.search("swimmer", "default", 0).normalised == 1.0
    assert [(r.method, r.finished) for r in results.final] == [("d2c", 2), ("default", 2)]
    assert len(results.crossover) == 4 and all(r.finished == 2 for r in results.crossover)
    cells = {(r.morphology, r.reward): r for r in results.crossover}
    means = [cells[k].mean for k in (("d2c", "d2c"), ("d2c", "default"), ("default", "d2c"), ("default", "default"))]
    assert results.delta_int("swimmer") == pytest.approx(means[0] - means[1] - means[2] + means[3])
    for r in results.final + results.crossover:  # every retraining left the trainer's complete result behind
        for cid, s in zip(r.candidate_ids, r.scores, strict=True):
            assert json.loads((out / "artifacts" / "real" / cid / "result.json").read_text())["s"] == pytest.approx(s)
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "artifacts").rglob("result.json")}
    assert main(["experiment", "run", "--resume", "real", "--out", str(out)]) == 0
    assert {p: p.stat().st_mtime_ns for p in (out / "artifacts").rglob("result.json")} == mtimes  # nothing retrained
    db.dispose()
    print(f"\nreal experiment wall time: {wall:.0f} s")
