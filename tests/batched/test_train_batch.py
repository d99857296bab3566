"""train_batch end to end at a tiny budget: one compile for K = 3, results and artifacts as train_candidate
writes them, each candidate equal to its own K = 1 run, no recompilation for new designs or seeds,
the persistent compilation cache, resume, and refusal of unusable jobs."""

from __future__ import annotations

import jax
import jax.numpy as jp
import numpy as np
import pytest

from services.trainer_worker import artifacts, policy_io
from services.trainer_worker.batched.compile_count import CompileCounter
from services.trainer_worker.batched.reward_dispatch import RewardTable, slot_of
from services.trainer_worker.batched.runner import (
    PROGRAM_NAME,
    BatchRejected,
    TrainingDiverged,
    batch_inputs,
    cached_programs,
    check_batch,
    clear_program_cache,
    fingerprint,
    lower_program,
    reward_table,
    run_batch,
    train_batch,
)
from services.trainer_worker.result import CandidateResult, CurvePoint
from shared.rewards.compile import compile_reward

pytestmark = pytest.mark.slow

STOCK_KEYS = {"ctrl", "forward", "healthy"}
PAPER_KEYS = {"bounce", "ctrl", "forward", "height", "lateral", "quat", "smooth", "spin", "upright", "upright_bonus"}


def test_one_compilation_trains_the_whole_batch(first_batch):
    counter, run = first_batch["counter"], first_batch["run"]
    # Compiled here, or loaded from a persistent cache an earlier session filled: one executable either way.
    assert counter.compiles(PROGRAM_NAME) + counter.cache_loads(PROGRAM_NAME) == 1
    assert [(c.width, c.candidates) for c in run.calls] == [(3, 3)]
    # The call's counts travel with it and with every candidate it trained (docs/training.md, timing).
    counts = (counter.compiles(PROGRAM_NAME), counter.cache_loads(PROGRAM_NAME))
    assert (run.calls[0].compiles, run.calls[0].cache_loads) == counts
    assert {(r.timing.compiles, r.timing.cache_loads) for r in run.results} == {counts}
    assert len({r.timing.call_id for r in run.results}) == 1 and len(run.results[0].timing.call_id) == 32
    assert run.calls[0].run_s > 0 and len(run.calls[0].fingerprint) == 64


def test_results_and_artifacts_have_the_reference_layout(first_batch, ant, reward_sources):
    for job, result in zip(first_batch["jobs"], first_batch["run"].results, strict=True):
        hp = job.hyperparams()
        assert isinstance(result, CandidateResult) and result.candidate_id == job.candidate_id
        assert artifacts.read_result(job.artifact_dir) == result
        assert result.fingerprint == job.fingerprint() and result.seed == job.seed
        assert result.steps.actual == result.steps.expected == hp.expected_env_steps() == 2048
        assert result.s == result.evaluation["stochastic"].s > 0 and np.isfinite(result.s_3d)
        assert result.evaluation["deterministic"].deterministic and result.evaluation["stochastic"].episodes == 16
        assert result.device["trainer"] == "batched_ppo" and result.device["batch_width"] == 3
        call = first_batch["run"].calls[0]  # the batch's shared costs (docs/training.md, timing)
        assert (result.timing.batch_width, result.timing.batch_candidates) == (3, 3)
        assert result.timing.compile_s == call.compile_s and result.timing.brax_steps_per_second is None
        assert result.timing.batch_steps_per_second == pytest.approx(3 * 2048 / (call.compile_s + call.run_s))
        own = STOCK_KEYS if job.reward_source == reward_sources["stock"] else PAPER_KEYS
        for summary in result.evaluation.values():  # a candidate reports its own program's components only
            assert set(summary.reward_components) == own

        directory = artifacts.Path(job.artifact_dir)
        assert {p.name for p in directory.iterdir()} == set(result.artifacts.values())
        assert (directory / artifacts.DESIGN).read_text() == ant.design_space.to_xml(job.params, job.physics)
        assert (directory / artifacts.REWARD).read_text() == job.reward_source
        curve = artifacts.read_curve(directory)
        assert [p.steps for p in curve] == [0, 1024, 2048] and all(isinstance(p, CurvePoint) for p in curve)
        rollout = np.load(directory / artifacts.ROLLOUT)
        assert rollout["qpos"].shape == (hp.episode_length + 1, 15) and str(rollout["task"]) == "ant"
        policy = policy_io.load_inference_fn(directory, deterministic=True)
        action = np.asarray(policy(jp.zeros(ant.obs_size), jax.random.PRNGKey(0)))
        assert action.shape == (ant.action_size,) and np.all(np.abs(action) <= 1.0)


def test_each_candidate_equals_its_own_k1_run(first_batch, make_jobs, tmp_path, reward_sources,
                                              assert_same_training):
    """K = 3 against three K = 1 runs with the same seeds. A K = 1 run uses the round's program (same
    width, padded; same reward table), so the comparison is exact; a program of another width rounds
    differently and the chaos of training makes that a different sample (docs/batched-training.md)."""
    round_rewards = [reward_sources["stock"], reward_sources["paper"]]
    with CompileCounter() as counter:
        singles, folders = [], []
        for job in first_batch["jobs"]:
            alone = job.model_copy(update={"artifact_dir": str(tmp_path / job.candidate_id)})
            singles.append(train_batch([alone], width=3, reward_sources=round_rewards)[0])
            folders.append(alone.artifact_dir)
    assert counter.compiles(PROGRAM_NAME) == counter.cache_loads(PROGRAM_NAME) == 0
    for job, batched, single, folder in zip(first_batch["jobs"], first_batch["run"].results, singles, folders,
                                            strict=True):
        assert single.s == pytest.approx(batched.s, rel=1e-4)
        assert_same_training(single, batched, folder, job.artifact_dir)  # in fact bitwise


def test_new_designs_and_seeds_reuse_the_compiled_program(first_batch, make_jobs, tmp_path, ant_designs):
    scaled = [[round(v * 1.1, 4) for v in d] for d in ant_designs]
    jobs = make_jobs(tmp_path, designs=scaled, seeds=(11, 12, 13), prefix="n")
    with CompileCounter() as counter:
        run = run_batch(jobs)
    assert counter.compiles(PROGRAM_NAME) == counter.cache_loads(PROGRAM_NAME) == 0
    assert {(r.timing.compiles, r.timing.cache_loads) for r in run.results} == {(0, 0)}
    assert run.results[0].timing.call_id != first_batch["run"].results[0].timing.call_id  # another call
    assert run.calls[0].fingerprint == first_batch["run"].calls[0].fingerprint
    # The designs are inputs, not constants: other bodies, other scores.
    assert all(r.s != f.s for r, f in zip(run.results, first_batch["run"].results, strict=True))


def test_new_reward_code_is_a_new_program(first_batch, ant, reward_sources):
    """What does recompile: a reward table with other code (same number of slots) lowers to another
    program; the same table with other designs and seeds lowers to the same one."""
    prepared, _ = check_batch(first_batch["jobs"])
    table = reward_table(ant, prepared)
    inputs = batch_inputs(prepared, table, 3)
    (compiled,) = [p for p in cached_programs() if p.fingerprint == first_batch["run"].calls[0].fingerprint]
    assert compiled.key.reward_shas == table.shas
    variant = reward_sources["stock"].replace("reward = forward + healthy - ctrl", "reward = forward + healthy - 2.0 * ctrl")
    assert variant != reward_sources["stock"]
    other = RewardTable(ant, [slot_of(s, compile_reward(s)) for s in (variant, reward_sources["paper"])])
    assert len(other.slots) == len(table.slots)
    _, lowered = lower_program("ant", prepared[0].hp, other, inputs._replace(
        reward_index=jp.asarray([other.index(slot_of(variant, None).sha256)] * 3, dtype=jp.int32)))
    assert fingerprint(lowered) != compiled.fingerprint


def test_a_diverging_candidate_does_not_take_the_batch_down(first_batch, tmp_path, monkeypatch):
    """Candidates whose training ends non-finite (brax's ppo.train fails them with an AssertionError)
    get no result.json; the others are written. The divergence is injected into the real outputs."""
    (compiled,) = [p for p in cached_programs() if p.fingerprint == first_batch["run"].calls[0].fingerprint]
    real = compiled.executable

    def diverging(inputs):
        out = real(inputs)
        return out._replace(policy=jax.tree_util.tree_map(lambda x: x.at[1].set(jp.nan), out.policy))

    monkeypatch.setattr(compiled, "executable", diverging)
    jobs = [j.model_copy(update={"artifact_dir": str(tmp_path / j.candidate_id)}) for j in first_batch["jobs"]]
    with pytest.raises(TrainingDiverged) as info:
        train_batch(jobs)
    assert list(info.value.diverged) == ["c1"] and "non-finite policy" in info.value.diverged["c1"]
    assert info.value.results[1] is None and artifacts.read_result(jobs[1].artifact_dir) is None
    for i in (0, 2):
        assert info.value.results[i] == artifacts.read_result(jobs[i].artifact_dir)
        assert info.value.results[i].s == first_batch["run"].results[i].s


def test_the_persistent_cache_serves_a_fresh_program_cache(first_batch, tmp_path):
    """As a new process would: no in-process executables, so the program is traced and lowered again,
    and XLA's executable comes from the persistent compilation cache, not from a compiler."""
    jobs = [j.model_copy(update={"artifact_dir": str(tmp_path / j.candidate_id)}) for j in first_batch["jobs"]]
    clear_program_cache()
    with CompileCounter() as counter:
        run = run_batch(jobs)
    assert counter.compiles(PROGRAM_NAME) == 0 and counter.cache_loads(PROGRAM_NAME) == 1
    assert {(r.timing.compiles, r.timing.cache_loads) for r in run.results} == {(0, 1)}
    assert [r.s for r in run.results] == [r.s for r in first_batch["run"].results]


def test_resume_returns_completed_results_without_training(first_batch):
    with CompileCounter() as counter:
        run = run_batch(first_batch["jobs"])
    assert run.calls == [] and counter.compiles(PROGRAM_NAME) == counter.cache_loads(PROGRAM_NAME) == 0
    assert run.results == first_batch["run"].results


def test_an_unusable_job_stops_the_batch_before_anything_runs(make_jobs, tmp_path):
    jobs = make_jobs(tmp_path)
    bad_design = jobs[1].model_copy(update={"params": [-0.25, *jobs[1].params[1:]]})
    bad_reward = jobs[2].model_copy(update={"reward_source": jobs[2].reward_source.replace(
        'metrics["ctrl_cost"]', 'metrics["no_such_key"]')})
    with pytest.raises(BatchRejected) as info:
        train_batch([jobs[0], bad_design, bad_reward])
    assert set(info.value.rejected) == {"c1", "c2"} and [j.candidate_id for j in info.value.accepted] == ["c0"]
    assert info.value.rejected["c1"].part == "design" and info.value.rejected["c2"].part == "reward"
    assert not any(tmp_path.iterdir())
    with pytest.raises(ValueError, match="share candidate_id"):
        train_batch([jobs[0], jobs[0]])

