"""Successive halving of a round's candidates (RunSpec.schedule = "halving") against the engine fakes:
rung budgets, who continues, the archive's records, env steps saved, resume, every method."""

from __future__ import annotations

import pytest
from engine_fakes import FakeTrainer

from services.orchestrator.engine import step_keys
from services.orchestrator.engine.spec import Method, RunSpec
from services.trainer_worker.hyperparams import Budget, resolve

TOTAL = resolve("ant", Budget(profile="smoke")).num_timesteps  # 2,048 env steps


def spec(**kw):
    return RunSpec(**{"task": "ant", "rounds": 1, "designs": 4, "rewards": 4, "budget": "smoke",
                      "schedule": "halving", **kw})


def test_halving_trains_all_to_the_first_rung_and_the_top_half_onwards(harness):
    engine, _, _, trainer, _, _, events = harness()
    out = engine.run(spec(), "run-h")
    targets = [j.stop_at_steps for j in trainer.jobs]
    # 16 candidates to budget/4, the top 8 to budget/2, the top 4 to the full budget (no stop).
    assert targets == [TOTAL // 4] * 16 + [TOTAL // 2] * 8 + [None] * 4
    round1 = out.rounds[0]
    by_rung = {}
    for c in round1.candidates:
        by_rung.setdefault(c.stopped_rung, []).append(c)
    assert {r: len(cs) for r, cs in by_rung.items()} == {0: 8, 1: 4, None: 4}
    # Stopped candidates keep S at their rung and no S; the full-budget ones have S and the full steps.
    for c in by_rung[0] + by_rung[1]:
        assert c.s is None and c.s_rung is not None and c.env_steps == TOTAL // 4 * (1 + c.stopped_rung)
    assert all(c.s is not None and c.env_steps == TOTAL and c.s_rung is None for c in by_rung[None])
    # Who continued: the top half by S at each rung (the fake's rung S ranks as its full S).
    final_s = {c.candidate_id: c.s_rung * TOTAL / c.env_steps for c in by_rung[0] + by_rung[1]}
    assert min(c.s for c in by_rung[None]) > max(final_s.values())
    assert min(final_s[c.candidate_id] for c in by_rung[1]) > max(final_s[c.candidate_id] for c in by_rung[0])
    # The winner trained to the full budget; rankings see full-budget S only.
    winner = next(c for c in round1.candidates if c.candidate_id == round1.winner_id)
    assert winner.stopped_rung is None and winner.s == max(c.s for c in by_rung[None])
    assert out.best.candidate_id == winner.candidate_id
    assert {e.candidate_id for e in engine_scored(out)} == {c.candidate_id for c in by_rung[None]}
    # Half the env steps of the full schedule: 8 x B/4 + 4 x B/2 + 4 x B = 8 B against 16 B.
    assert sum(c.env_steps for c in round1.candidates) == 8 * TOTAL
    rungs = [d for e, d in events if e == "rung"]
    assert [(d["rung"], d["steps"], d["trained"], len(d["continue"])) for d in rungs] == [
        (0, TOTAL // 4, 16, 8), (1, TOTAL // 2, 8, 4)]


def engine_scored(out):
    return [c for c in out.archive if c.s is not None]


def test_eta_and_rungs_are_configurable(harness):
    engine, _, _, trainer, _, _, _ = harness()
    out = engine.run(spec(halving_eta=3, halving_rungs=1), "run-h3")
    assert [j.stop_at_steps for j in trainer.jobs] == [TOTAL // 3] * 16 + [None] * 6  # ceil(16 / 3) = 6
    assert sum(1 for c in out.rounds[0].candidates if c.stopped_rung == 0) == 10


def test_the_full_schedule_is_the_default_and_trains_everything_to_the_budget(harness):
    engine, _, _, trainer, _, _, _ = harness()
    assert RunSpec(task="ant").schedule == "full"
    engine.run(spec(schedule="full"), "run-f")
    assert [j.stop_at_steps for j in trainer.jobs] == [None] * 16


def test_failed_candidates_at_a_rung_stop_and_never_win(harness):
    engine, *_ = harness()
    best = engine.run(spec(), "run-x").best.candidate_id
    engine2, _, _, trainer2, _, _, _ = harness(FakeTrainer(fail={best}))
    out = engine2.run(spec(), "run-x")
    failed = next(c for c in out.rounds[0].candidates if c.candidate_id == best)
    assert failed.state.value == "failed" and failed.stopped_rung == 0 and failed.s is None
    assert out.rounds[0].winner_id not in (None, best)
    assert [j.stop_at_steps for j in trainer2.jobs].count(TOTAL // 4) == 16


def test_resume_repeats_no_training_and_decides_the_same(harness):
    engine, _, _, trainer, store, _, _ = harness()
    out = engine.run(spec(), "run-r")
    keys = [k for k in store.keys("run-r") if step_keys.parse(k) and step_keys.parse(k).kind == "rung"]
    assert len(keys) == 16 + 8 and all(step_keys.parse(k).index in (0, 1) for k in keys)
    trained = len(trainer.jobs)
    again = engine.run(spec(), "run-r")
    assert len(trainer.jobs) == trained
    assert [c.model_dump() for c in again.rounds[0].candidates] == [c.model_dump() for c in out.rounds[0].candidates]


@pytest.mark.parametrize("method", [Method.EUREKA, Method.SINGLE_AGENT, Method.ROBOMORE])
def test_every_method_takes_the_schedule(harness, method):
    engine, _, _, trainer, _, _, _ = harness()
    engine.run(spec(method=method, designs=4, rewards=2), f"run-{method.value}")
    targets = [j.stop_at_steps for j in trainer.jobs]
    assert TOTAL // 4 in targets and None in targets, method


def test_d2c_run_flags_and_bad_values_name_the_flag():
    import argparse

    from cli.run import UsageError, spec_from_args

    base = dict(task="ant", method="d2c", rounds=1, designs=4, rewards=4, budget="smoke", llm="offline", seed=0,
                select="s", robustness="default", physics="reference")
    spec_ = spec_from_args(argparse.Namespace(**base, schedule="halving", eta=3, rungs=1))
    assert (spec_.schedule, spec_.halving_eta, spec_.halving_rungs) == ("halving", 3, 1)
    with pytest.raises(UsageError, match="--schedule"):
        spec_from_args(argparse.Namespace(**base, schedule="quarter", eta=2, rungs=2))
    with pytest.raises(UsageError, match="--eta: .*greater than or equal to 2"):
        spec_from_args(argparse.Namespace(**base, schedule="halving", eta=1, rungs=2))
