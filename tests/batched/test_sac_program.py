"""Batched SAC (hopper, walker2d): the program against brax's sac.train (epoch arithmetic, keys and initial
networks, the replay buffer against brax's own), a K = 2 hopper round end to end (one compile, results and
artifacts as train_candidate writes them, bitwise equal under a permutation and alone), a mixed
hopper/walker2d batch (two programs), and the replay memory limit."""

from __future__ import annotations

import jax
import jax.numpy as jp
import numpy as np
import pytest

from services.trainer_worker import artifacts, brax_compat, policy_io
from services.trainer_worker.batched.candidate_env import template_env
from services.trainer_worker.batched.replay import RingReplay
from services.trainer_worker.batched.reward_dispatch import RewardTable, component_keys, slot_of
from services.trainer_worker.batched.runner import (
    SAC_PROGRAM_NAME,
    BatchRejected,
    batch_inputs,
    cached_programs,
    check_batch,
    replay_limit,
    reward_table,
    train_batch,
)
from services.trainer_worker.batched.sac import SACProgram, replay_buffer_bytes
from services.trainer_worker.batched.stacking import StructureMismatch, common_structure, load_system, take
from services.trainer_worker.hyperparams import PAPER, SMOKE, Budget, resolve
from services.trainer_worker.result import CurvePoint
from shared.rewards.compile import compile_reward
from shared.tasks import get_task

SAC_TASKS = sorted(name for name, hp in PAPER.items() if hp.algorithm == "sac")
STOCK_KEYS = {"ctrl", "forward", "healthy"}


def _program(task_name: str, hp, **kwargs) -> SACProgram:
    task = get_task(task_name)
    source = task.stock_reward_source()
    return SACProgram(template_env(task_name), hp, RewardTable(task, [slot_of(source, compile_reward(source))]),
                      **kwargs)


# ---- the program against brax's sac.train (no compilation) ------------------------------------------------
@pytest.mark.parametrize("task_name", SAC_TASKS)
@pytest.mark.parametrize("profile", ["paper", "smoke"])
def test_env_steps_follow_brax_epoch_arithmetic(task_name, profile):
    hp = (PAPER if profile == "paper" else SMOKE)[task_name]
    program = _program(task_name, hp)
    assert program.total_env_steps == hp.expected_env_steps()
    steps = program.curve_steps()
    assert len(steps) == hp.num_evals and steps[0] == 0 and steps[-1] == hp.expected_env_steps()
    assert steps[1] - program.prefill_env_steps == steps[2] - steps[1]  # the prefill comes before epoch 1
    if profile == "paper":  # docs/training.md's table: 400,032 and 500,040 env steps
        assert program.total_env_steps == {"hopper": 400_032, "walker2d": 500_040}[task_name]


def test_a_budget_smaller_than_the_prefill_or_a_ppo_budget_is_refused():
    short = resolve("hopper", Budget(profile="smoke", overrides={"num_timesteps": 260, "num_envs": 48}))
    with pytest.raises(ValueError, match="num_timesteps = 260 must cover the replay prefill of 288 env steps"):
        _program("hopper", short)
    with pytest.raises(ValueError, match="SACProgram trains SAC hyperparameters, got algorithm = 'ppo'"):
        _program("hopper", SMOKE["ant"])


def test_replay_bytes_per_candidate_at_the_papers_budget():
    # max_replay_size x (2 x obs + action + reward, discount, truncation) float32 values
    assert replay_buffer_bytes(11, 3, PAPER["hopper"]) == 50_000 * (2 * 11 + 3 + 3) * 4 == 5_600_000
    assert replay_buffer_bytes(17, 6, PAPER["walker2d"]) == 65_536 * (2 * 17 + 6 + 3) * 4 == 11_272_192
    assert _program("walker2d", PAPER["walker2d"]).replay_bytes == 11_272_192


def test_ring_buffer_keeps_the_newest_transitions_and_samples_what_brax_samples():
    """Capacity 5, batches of 2: past capacity the oldest rows are overwritten; samples come only from
    the filled part, and are the very transitions brax's UniformSamplingQueue returns for the same key."""
    from brax.training.replay_buffers import UniformSamplingQueue

    dummy = {"x": jp.zeros((2,)), "t": 0.0}
    ring, queue = RingReplay(5, dummy, 64), UniformSamplingQueue(5, dummy, 64)
    key = jax.random.PRNGKey(4)
    state, brax_state = ring.init(key), queue.init(key)
    for b in range(4):
        t = jp.arange(2 * b, 2 * b + 2, dtype=jp.float32) + 1.0  # transitions 1..8, never 0 (the empty rows)
        batch = {"x": jp.stack([t, -t], axis=1), "t": t}
        state, brax_state = ring.insert(state, batch), queue.insert(brax_state, batch)
        state, sample = ring.sample(state)
        brax_state, brax_sample = queue.sample(brax_state)
        held = set(range(max(1, 2 * b + 3 - 5), 2 * b + 3))  # the newest min(inserted, 5) transitions
        assert set(np.asarray(sample["t"]).astype(int)) <= held and int(ring.size(state)) == len(held)
        np.testing.assert_array_equal(np.asarray(sample["t"]), np.asarray(brax_sample["t"]))
        np.testing.assert_array_equal(np.asarray(sample["x"]), np.asarray(brax_sample["x"]))
    # 8 inserted into 5 rows: 6, 7, 8 overwrote 1, 2, 3 in ring order; 4 and 5 are the oldest left.
    np.testing.assert_array_equal(np.asarray(state.data[:, 0]), [6.0, 7.0, 8.0, 4.0, 5.0])  # rows: (t, x0, x1)
    assert int(state.inserted) == 8
    with pytest.raises(ValueError, match="cannot insert 6 transitions at once into a replay buffer of capacity 5"):
        ring.insert(state, {"x": jp.zeros((6, 2)), "t": jp.zeros(6)})


def test_keys_and_initial_state_are_brax_sac_trains(hopper, monkeypatch):
    """Same seed -> the same initial training state as brax's sac.train (networks, target networks,
    optimiser states, log alpha, normaliser): its `_init_training_state` is wrapped to record what it
    built and stop the run there, before anything compiles."""
    from brax import envs
    from brax.training.agents.sac import train as sac

    from shared.envs import CoDesignEnv

    class Stop(Exception):
        pass

    captured = {}
    build = sac._init_training_state

    def recording(**kwargs):
        captured["state"] = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], build(**kwargs))  # device 0
        raise Stop

    class KnownObservationSize(envs.Wrapper):
        @property
        def observation_size(self):  # brax's would run an un-jitted reset (a minute of op-by-op MJX)
            return hopper.obs_size

    brax_compat.install()
    monkeypatch.setattr(sac, "_init_training_state", recording)
    hp = resolve("hopper", Budget(profile="smoke", overrides={"episode_length": 32}))
    env = CoDesignEnv(hopper, hopper.design_space.to_xml(hopper.design_space.default))
    seed = 7
    with pytest.raises(Stop):
        sac.train(environment=KnownObservationSize(brax_compat.keep_metric_keys(env)), num_timesteps=hp.num_timesteps,
                  episode_length=hp.episode_length, num_envs=hp.num_envs, batch_size=hp.batch_size,
                  learning_rate=hp.learning_rate, min_replay_size=hp.min_replay_size,
                  max_replay_size=hp.max_replay_size, num_evals=hp.num_evals,
                  normalize_observations=hp.normalize_observations, max_devices_per_host=1, seed=seed)
    theirs = captured["state"]
    program = _program("hopper", hp)

    def ours(seed):
        network = program.network(hopper.obs_size, hopper.action_size)
        return program.initial_state(network, program.keys(seed), hopper.obs_size)

    mine = ours(jp.int32(seed))  # eagerly: a few small ops, no compilation worth having
    assert jax.tree_util.tree_structure(mine) == jax.tree_util.tree_structure(theirs)
    for got, want in zip(jax.tree_util.tree_leaves(mine), jax.tree_util.tree_leaves(theirs), strict=True):
        np.testing.assert_array_equal(np.asarray(got), want)
    assert float(mine.alpha_params) == 0.0  # log alpha starts at 0 (alpha = 1)
    other = ours(jp.int32(seed + 1))
    for a, b in ((other.policy_params, mine.policy_params), (other.q_params, mine.q_params)):
        assert not all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(
            jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True))


# ---- a hopper round (one compiled program, shared by the tests below) -------------------------------------
@pytest.mark.slow
def test_one_compilation_trains_the_hopper_round(hopper_batch):
    counter, run = hopper_batch["counter"], hopper_batch["run"]
    # Compiled here, or loaded from a persistent cache an earlier session filled: one executable either way.
    assert counter.compiles(SAC_PROGRAM_NAME) + counter.cache_loads(SAC_PROGRAM_NAME) == 1
    assert [(c.width, c.candidates, c.algorithm) for c in run.calls] == [(2, 2, "sac")]
    assert run.calls[0].env_steps == 2 * 1024 and len(run.calls[0].fingerprint) == 64


@pytest.mark.slow
def test_sac_results_and_artifacts_have_the_reference_layout(hopper_batch, hopper, task_rewards):
    call = hopper_batch["run"].calls[0]
    for job, result in zip(hopper_batch["jobs"], hopper_batch["run"].results, strict=True):
        hp = job.hyperparams()
        assert result.candidate_id == job.candidate_id and artifacts.read_result(job.artifact_dir) == result
        assert result.algorithm == "sac" and result.fingerprint == job.fingerprint()
        # 256 prefill steps + 2 epochs x 24 actor steps x 16 envs
        assert result.steps.actual == result.steps.expected == hp.expected_env_steps() == 1024
        assert np.isfinite(result.s) and result.s == result.evaluation["stochastic"].s and result.s_3d > 0
        assert result.evaluation["deterministic"].deterministic and result.evaluation["stochastic"].episodes == 16
        assert result.device["trainer"] == "batched_sac" and result.device["batch_width"] == 2
        timing = result.timing
        assert (timing.batch_width, timing.batch_candidates, timing.compile_s) == (2, 2, call.compile_s)
        assert timing.train_time_s == pytest.approx(call.compile_s + call.run_s)
        assert timing.batch_steps_per_second == pytest.approx(2048 / (call.compile_s + call.run_s))
        assert timing.steps_per_second == pytest.approx(timing.batch_steps_per_second / 2)
        assert 0 < timing.batch_wall_time_s <= timing.wall_time_s
        own = set(component_keys(hopper, compile_reward(job.reward_source)))
        assert own == STOCK_KEYS if job.reward_source == task_rewards("hopper")["stock"] else own != STOCK_KEYS
        for summary in result.evaluation.values():  # a candidate reports its own program's components only
            assert set(summary.reward_components) == own

        directory = artifacts.Path(job.artifact_dir)
        assert {p.name for p in directory.iterdir()} == set(result.artifacts.values())
        assert (directory / artifacts.DESIGN).read_text() == hopper.design_space.to_xml(job.params, job.physics)
        curve = artifacts.read_curve(directory)
        assert [p.steps for p in curve] == [0, 640, 1024] and all(isinstance(p, CurvePoint) for p in curve)
        assert all(p.source == "d2c_evaluator" and np.isfinite(p.s) for p in curve)
        rollout = np.load(directory / artifacts.ROLLOUT)
        assert rollout["qpos"].shape == (hp.episode_length + 1, 6) and str(rollout["task"]) == "hopper"
        assert result.policy.algorithm == "sac" and result.policy.normalize_observations
        assert result.policy.network == policy_io.network_config("sac")
        policy = policy_io.load_inference_fn(directory, deterministic=True)
        action = np.asarray(policy(jp.ones(hopper.obs_size), jax.random.PRNGKey(0)))
        assert action.shape == (hopper.action_size,) and np.all(np.abs(action) <= 1.0)
    first, second = (policy_io.load_inference_fn(j.artifact_dir) for j in hopper_batch["jobs"])
    obs = jp.linspace(-1.0, 1.0, hopper.obs_size)
    assert not np.allclose(np.asarray(first(obs, jax.random.PRNGKey(0))), np.asarray(second(obs, jax.random.PRNGKey(0))))


@pytest.mark.slow
def test_the_program_runs_brax_sacs_schedule(hopper_batch, hopper):
    """The executable's own outputs: gradient steps, env steps, the buffer's fill (the ring wrapped: 1,024
    transitions into 512 rows), the tuned temperature."""
    (compiled,) = [p for p in cached_programs() if p.fingerprint == hopper_batch["run"].calls[0].fingerprint]
    prepared, _ = check_batch(hopper_batch["jobs"])
    inputs = batch_inputs(prepared, reward_table(hopper, prepared), 2)
    outputs = jax.device_get(compiled.executable(inputs))
    program = compiled.program
    assert program.total_gradient_steps == 2 * 24 * 2
    for i in range(2):
        out = take(outputs, i)
        assert (int(out.gradient_steps.hi) << 32 | int(out.gradient_steps.lo)) == 96
        assert (int(out.env_steps.hi) << 32 | int(out.env_steps.lo)) == 1024
        # Epoch 1: 272, 288, ..., 512 (16 steps), then 512 (8 steps): mean 432; epoch 2: full, 512.
        np.testing.assert_array_equal(out.losses["buffer_current_size"], [432.0, 512.0])
        assert np.isfinite(out.alpha) and out.alpha != 1.0  # automatic entropy tuning moved alpha
        assert all(np.all(np.isfinite(v)) for v in out.losses.values())


@pytest.mark.slow
def test_permuted_and_single_candidates_equal_the_round_bit_for_bit(hopper_batch, tmp_path, sac_run,
                                                                     assert_same_training, task_rewards):
    """Reversing the batch reverses the results exactly, and a candidate trained alone with the round's
    program (width 2, padded; same reward table) is exactly its run in the round: no recompilation."""
    jobs = hopper_batch["jobs"]
    reversed_jobs = [j.model_copy(update={"artifact_dir": str(tmp_path / "rev" / j.candidate_id)}) for j in jobs[::-1]]
    rev = sac_run(reversed_jobs)
    alone_job = jobs[1].model_copy(update={"artifact_dir": str(tmp_path / "alone")})
    rewards = [task_rewards("hopper")["stock"], task_rewards("hopper")["paper"]]
    alone = sac_run([alone_job], width=2, reward_sources=rewards)
    for done in (rev, alone):
        assert done["counter"].compiles(SAC_PROGRAM_NAME) == done["counter"].cache_loads(SAC_PROGRAM_NAME) == 0
        assert done["run"].calls[0].fingerprint == hopper_batch["run"].calls[0].fingerprint
    for job, result in zip(reversed_jobs, rev["run"].results, strict=True):
        original = next(i for i, j in enumerate(jobs) if j.candidate_id == job.candidate_id)
        assert_same_training(result, hopper_batch["run"].results[original], job.artifact_dir, jobs[original].artifact_dir)
    assert_same_training(alone["run"].results[0], hopper_batch["run"].results[1], alone_job.artifact_dir,
                         jobs[1].artifact_dir)


@pytest.mark.slow
def test_a_mixed_hopper_walker2d_batch_trains_in_two_programs(hopper_batch, tmp_path, job_factory, sac_run,
                                                               make_hopper_jobs, assert_same_training):
    """walker2d and hopper have different topologies, so they never share a program: the batch is split
    by task; the hopper pair reuses the round's program, the walker compiles its own."""
    walker = get_task("walker2d")
    with pytest.raises(StructureMismatch):
        common_structure([load_system(walker.design_space.to_xml(walker.design_space.default))],
                         template_env("hopper").sys)
    walker_job = job_factory("walker2d", tmp_path, [walker.design_space.default], [3], ["stock"], prefix="w",
                             overrides=hopper_batch["jobs"][0].budget.overrides)[0]
    hopper_jobs = make_hopper_jobs(tmp_path / "h")
    mixed = sac_run([hopper_jobs[0], walker_job, hopper_jobs[1]], width=2)
    run, counter = mixed["run"], mixed["counter"]
    assert counter.compiles(SAC_PROGRAM_NAME) + counter.cache_loads(SAC_PROGRAM_NAME) == 1  # the walker's only
    assert [(c.width, c.candidates) for c in run.calls] == [(2, 2), (2, 1)]
    assert run.calls[0].fingerprint == hopper_batch["run"].calls[0].fingerprint != run.calls[1].fingerprint
    assert [r.candidate_id for r in run.results] == ["h0", "w0", "h1"]
    walked = run.results[1]
    assert walked.task == "walker2d" and walked.algorithm == "sac" and np.isfinite(walked.s) and walked.s_3d > 0
    assert walked.steps.actual == 1024 and walked.device["batch_candidates"] == 1
    assert artifacts.read_result(walker_job.artifact_dir) == walked
    for i, j in ((0, 0), (2, 1)):
        assert_same_training(run.results[i], hopper_batch["run"].results[j], mixed["jobs"][i].artifact_dir,
                             hopper_batch["jobs"][j].artifact_dir)


# ---- replay memory -------------------------------------------------------------------------------------------
def test_a_batch_whose_replay_buffers_exceed_the_limit_is_refused(make_hopper_jobs, tmp_path, monkeypatch):
    jobs = make_hopper_jobs(tmp_path)  # 512 transitions x 28 float32 = 57,344 bytes each
    prepared, rejected = check_batch(jobs, replay_limit_bytes=2 * 57_344)
    assert not rejected and len(prepared) == 2
    with pytest.raises(BatchRejected) as info:
        train_batch(jobs, width=3, replay_limit_bytes=2 * 57_344)
    assert set(info.value.rejected) == {"h0", "h1"} and info.value.accepted == []
    message = str(info.value.rejected["h0"])
    assert info.value.rejected["h0"].part == "hyperparameters"
    for number in ("3 candidates x 57,344 bytes", "max_replay_size 512 x 112 bytes", "= 172,032 bytes",
                   "limit of 114,688 bytes", "width <= 2"):
        assert number in message
    assert not any(tmp_path.iterdir())  # nothing written
    monkeypatch.setenv("D2C_REPLAY_LIMIT_BYTES", "1000")
    assert replay_limit() == 1000 and set(check_batch(jobs)[1]) == {"h0", "h1"}
    monkeypatch.setenv("D2C_REPLAY_LIMIT_BYTES", "lots")
    with pytest.raises(ValueError, match="D2C_REPLAY_LIMIT_BYTES = 'lots' must be a whole number of bytes"):
        replay_limit()
    with pytest.raises(ValueError, match="positive number of bytes, got 0"):
        replay_limit(0)
