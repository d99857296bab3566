"""Brax's SAC as one pure function of a candidate's traced inputs, to be vmapped over candidates.

`SACProgram(template, hp, table).train(inputs)` trains and evaluates one candidate: no Python
state, no host callbacks, no design or seed baked in as a constant. `jax.jit(jax.vmap(train))`
then trains K candidates at once, each with its own model, reward slot, seed, networks, optimiser
states and replay buffer (services.trainer_worker.batched.runner).

The algorithm is brax 0.14.2's `sac.train` (brax/training/agents/sac/train.py) with the arguments
the reference trainer passes (services/trainer_worker/training.py::_train_sac), step for step:

- key derivation from the seed (process 0, one device), `envs.training.wrap` (vmap, episode length
  with truncation, auto-reset), brax's `TrainingState`;
- networks `sac_networks.make_sac_networks` (policy and twin Q, 256 × 256, relu, tanh-normal) and
  losses `sac_losses.make_losses` (reward scaling, discounting, target entropy −|A|/2), updated by
  `gradients.gradient_update_fn` with `optax.adam` (policy and Q at `learning_rate`, log α at brax's
  fixed 3e-4: automatic entropy tuning), target Q by Polyak averaging with brax's τ;
- the replay prefill: ceil(min_replay_size / num_envs) actor steps with the initial (untrained,
  stochastic) policy, as brax does, before the first epoch;
- each training step: one `acting.actor_step` of num_envs envs, `running_statistics.update` of the
  observation statistics (used by the networks where `normalize_observations` is on), insertion,
  one sample of batch_size × grad_updates_per_step transitions, `grad_updates_per_step` SGD steps
  (α, then Q with the old α, then the policy, then the target);
- the epoch arithmetic: max(num_evals − 1, 1) epochs of
  ceil((num_timesteps − prefill env steps) / (epochs × num_envs × action_repeat)) training steps.

Options the reference leaves at brax's defaults (τ, deterministic evaluation off, ...) are read from
`sac.train`'s own signature or checked against it when a program is built. Differences (all in
docs/batched-training.md): no `pmap` (one device: brax's pmean/psum over one device are the
identity); the replay buffer is a ring (replay.py) that samples the very transitions brax's
`UniformSamplingQueue` would; the training curve and the final runs use our evaluator
(services.trainer_worker.evaluation) from parameter snapshots taken where brax evaluates (before
the prefill and after every epoch), run after training.
"""

from __future__ import annotations

import inspect
from typing import Any, NamedTuple

import jax
import jax.numpy as jp
import optax

from services.trainer_worker import brax_compat, policy_io
from services.trainer_worker.batched import segments
from services.trainer_worker.batched.candidate_env import candidate_env
from services.trainer_worker.batched.evaluate import EvaluationRuns, evaluation_runs
from services.trainer_worker.batched.ppo import CandidateInputs
from services.trainer_worker.batched.replay import ReplayState, RingReplay
from services.trainer_worker.batched.reward_dispatch import RewardTable
from services.trainer_worker.batched.segments import evaluation_run
from services.trainer_worker.hyperparams import SACHyperparams
from shared.envs.codesign_env import CoDesignEnv

__all__ = ["ALPHA_LEARNING_RATE", "CandidateInputs", "SACOutputs", "SACProgram", "SACState", "replay_buffer_bytes"]

# sac.train builds its temperature optimiser as optax.adam(learning_rate=3e-4) whatever learning_rate is.
ALPHA_LEARNING_RATE = 3e-4


class SACState(NamedTuple):
    """The whole training state between two epochs (a segment boundary): what a checkpoint holds."""

    ts: Any  # brax's sac TrainingState: networks, target Q, optimiser states, log alpha, normaliser, counters
    env_state: Any  # the training envs
    buffer_state: ReplayState  # the candidate's replay ring
    local_key: jax.Array  # the key the next epoch splits
    epoch: jax.Array  # () int32: epochs done


class SACOutputs(NamedTuple):
    normalizer: Any  # running_statistics.RunningStatisticsState
    policy: Any
    alpha: jax.Array  # exp(log α) at the end of training
    env_steps: Any  # brax types.UInt64: prefill + training env steps
    gradient_steps: Any  # brax types.UInt64
    evaluations: EvaluationRuns  # curve points 0..P-1, then the stochastic and the deterministic run
    losses: dict[str, jax.Array]  # per-epoch means of brax's metrics (critic/actor/alpha loss, alpha, buffer size)


def _brax_sac_defaults() -> dict[str, Any]:
    from brax.training.agents.sac import train as sac

    return {name: p.default for name, p in inspect.signature(sac.train).parameters.items()
            if p.default is not inspect.Parameter.empty}


# What this module implements of brax's options; the reference passes none of them, so brax's
# defaults must be these (checked when a program is built). τ is read from the signature.
_FIXED_DEFAULTS = {"wrap_env": True, "wrap_env_fn": None, "deterministic_eval": False, "eval_env": None,
                   "randomization_fn": None, "restore_checkpoint_path": None, "checkpoint_logdir": None}


def _dummy_transition(obs_size: int, action_size: int):
    """The transition brax's sac.train gives its replay buffer as the data layout."""
    from brax.training import types

    obs, action = jp.zeros((obs_size,)), jp.zeros((action_size,))
    return types.Transition(observation=obs, action=action, reward=0.0, discount=0.0, next_observation=obs,
                            extras={"state_extras": {"truncation": 0.0}, "policy_extras": {}})


def replay_buffer(obs_size: int, action_size: int, hp: SACHyperparams) -> RingReplay:
    """The replay buffer sac.train would build for one device: max_replay_size rows, batch_size ×
    grad_updates_per_step transitions per sample."""
    return RingReplay(hp.max_replay_size, _dummy_transition(obs_size, action_size),
                      hp.batch_size * hp.grad_updates_per_step)


def replay_buffer_bytes(obs_size: int, action_size: int, hp: SACHyperparams) -> int:
    """Bytes of one candidate's replay buffer: max_replay_size × (2 × obs + action + 3) float32 values."""
    return replay_buffer(obs_size, action_size, hp).nbytes


class SACProgram:
    """The pure training function of one (task template, hyperparameters, reward table)."""

    def __init__(self, template: CoDesignEnv, hp: SACHyperparams, table: RewardTable,
                 eval_batch: int | None = None):
        if hp.algorithm != "sac":
            raise ValueError(f"SACProgram trains SAC hyperparameters, got algorithm = {hp.algorithm!r}")
        defaults = _brax_sac_defaults()
        changed = {k: defaults.get(k) for k, v in _FIXED_DEFAULTS.items() if defaults.get(k, v) != v}
        if changed:
            raise RuntimeError(f"brax's sac.train defaults changed ({changed}); the batched trainer implements "
                               f"{ {k: _FIXED_DEFAULTS[k] for k in changed} } — update batched/sac.py")
        self.template, self.hp, self.table = template, hp, table
        self.eval_batch = eval_batch
        self.tau = float(defaults["tau"])
        # brax's default network size, which is also what policy.msgpack records (policy_io.SAC_NETWORK).
        self.hidden_layer_sizes = tuple(policy_io.network_config("sac")["hidden_layer_sizes"])
        self.env_steps_per_actor_step = hp.action_repeat * hp.num_envs
        self.prefill_actor_steps = -(-hp.min_replay_size // hp.num_envs)
        self.prefill_env_steps = self.prefill_actor_steps * self.env_steps_per_actor_step
        if hp.num_timesteps < self.prefill_env_steps:
            raise ValueError(f"num_timesteps = {hp.num_timesteps} must cover the replay prefill of "
                             f"{self.prefill_env_steps} env steps (min_replay_size = {hp.min_replay_size})")
        self.epochs = max(hp.num_evals - 1, 1)  # brax's num_evals_after_init
        self.training_steps_per_epoch = -(-(hp.num_timesteps - self.prefill_env_steps)
                                          // (self.epochs * self.env_steps_per_actor_step))
        self.curve_points = self.epochs + 1
        task = template.task
        self.replay = replay_buffer(task.obs_size, task.action_size, hp)

    @property
    def total_env_steps(self) -> int:
        return self.prefill_env_steps + self.epochs * self.training_steps_per_epoch * self.env_steps_per_actor_step

    @property
    def total_gradient_steps(self) -> int:
        return self.epochs * self.training_steps_per_epoch * self.hp.grad_updates_per_step

    def curve_steps(self) -> list[int]:
        """Env steps at the curve points: 0 (before the prefill, as brax's first evaluation), then after each epoch."""
        per_epoch = self.training_steps_per_epoch * self.env_steps_per_actor_step
        return [0] + [self.prefill_env_steps + (i + 1) * per_epoch for i in range(self.epochs)]

    @property
    def replay_bytes(self) -> int:
        """Bytes of one candidate's replay buffer (the program holds one per candidate)."""
        return self.replay.nbytes

    # ---- pieces (also used by tests/batched to check them against brax) ----------------------------
    @staticmethod
    def keys(seed: jax.Array) -> dict[str, jax.Array]:
        """The keys sac.train derives from its seed (process 0, one device)."""
        rng = jax.random.PRNGKey(seed)
        rng, _ = jax.random.split(rng)  # sac.train's domain-randomisation key: unused
        global_key, local_key = jax.random.split(rng)
        local_key = jax.random.fold_in(local_key, 0)
        key_policy, key_q = jax.random.split(global_key)
        local_key, rb_key, env_key, _ = jax.random.split(local_key, 4)  # the last: brax's evaluator, not ours
        prefill_key, local_key = jax.random.split(local_key)
        # sac.train splits the buffer and prefill keys per local device; device 0 takes the first.
        return {"policy": key_policy, "q": key_q, "env": env_key, "buffer": jax.random.split(rb_key, 1)[0],
                "prefill": jax.random.split(prefill_key, 1)[0], "local": local_key}

    def network(self, obs_size: int, action_size: int):
        """brax's SAC networks as sac.train builds them through its default network_factory."""
        from brax.training.acme import running_statistics
        from brax.training.agents.sac import networks as sac_networks

        normalize = running_statistics.normalize if self.hp.normalize_observations else (lambda x, y: x)
        return sac_networks.make_sac_networks(observation_size=obs_size, action_size=action_size,
                                              preprocess_observations_fn=normalize,
                                              hidden_layer_sizes=self.hidden_layer_sizes)

    def optimizers(self):
        """(alpha, policy, q) optimisers of sac.train."""
        lr = self.hp.learning_rate
        return optax.adam(learning_rate=ALPHA_LEARNING_RATE), optax.adam(learning_rate=lr), optax.adam(learning_rate=lr)

    def initial_state(self, network, keys: dict[str, jax.Array], obs_size: int):
        """sac.train's `_init_training_state` without the device replication."""
        from brax.training import types
        from brax.training.acme import running_statistics, specs
        from brax.training.agents.sac.train import TrainingState

        alpha_optimizer, policy_optimizer, q_optimizer = self.optimizers()
        log_alpha = jp.asarray(0.0, dtype=jp.float32)
        policy_params = network.policy_network.init(keys["policy"])
        q_params = network.q_network.init(keys["q"])
        return TrainingState(
            policy_optimizer_state=policy_optimizer.init(policy_params), policy_params=policy_params,
            q_optimizer_state=q_optimizer.init(q_params), q_params=q_params, target_q_params=q_params,
            gradient_steps=types.UInt64(hi=0, lo=0), env_steps=types.UInt64(hi=0, lo=0),
            alpha_optimizer_state=alpha_optimizer.init(log_alpha), alpha_params=log_alpha,
            normalizer_params=running_statistics.init_state(specs.Array((obs_size,), jp.dtype("float32"))))

    # ---- the pure function, and its segments ----------------------------------------------------------
    def _parts(self, inputs: CandidateInputs):
        """The candidate's env, networks, prefill and epoch functions (traced per call; no state of their own)."""
        from brax import envs
        from brax.training import acting, gradients
        from brax.training.acme import running_statistics
        from brax.training.agents.sac import losses as sac_losses
        from brax.training.agents.sac import networks as sac_networks
        from brax.training.agents.sac.train import TrainingState

        hp, tau, replay = self.hp, self.tau, self.replay
        env = candidate_env(self.template, inputs.sys, inputs.init_q, self.table.dispatcher(inputs.reward_index))
        train_env = envs.training.wrap(brax_compat.keep_metric_keys(env), episode_length=hp.episode_length,
                                       action_repeat=hp.action_repeat)
        keys = self.keys(inputs.seed)
        env_state = train_env.reset(jax.random.split(keys["env"], hp.num_envs))
        obs_size, action_size = int(env_state.obs.shape[-1]), env.action_size
        network = self.network(obs_size, action_size)
        make_policy = sac_networks.make_inference_fn(network)
        alpha_optimizer, policy_optimizer, q_optimizer = self.optimizers()
        alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
            sac_network=network, reward_scaling=hp.reward_scaling, discounting=hp.discounting,
            action_size=action_size)
        alpha_update = gradients.gradient_update_fn(alpha_loss, alpha_optimizer, pmap_axis_name=None)
        critic_update = gradients.gradient_update_fn(critic_loss, q_optimizer, pmap_axis_name=None)
        actor_update = gradients.gradient_update_fn(actor_loss, policy_optimizer, pmap_axis_name=None)

        def sgd_step(carry, transitions):
            ts, key = carry
            key, key_alpha, key_critic, key_actor = jax.random.split(key, 4)
            alpha_loss_value, alpha_params, alpha_optimizer_state = alpha_update(
                ts.alpha_params, ts.policy_params, ts.normalizer_params, transitions, key_alpha,
                optimizer_state=ts.alpha_optimizer_state)
            alpha = jp.exp(ts.alpha_params)  # the critic and the actor use α from before this step's update
            critic_loss_value, q_params, q_optimizer_state = critic_update(
                ts.q_params, ts.policy_params, ts.normalizer_params, ts.target_q_params, alpha, transitions,
                key_critic, optimizer_state=ts.q_optimizer_state)
            actor_loss_value, policy_params, policy_optimizer_state = actor_update(
                ts.policy_params, ts.normalizer_params, ts.q_params, alpha, transitions, key_actor,
                optimizer_state=ts.policy_optimizer_state)
            target_q_params = jax.tree_util.tree_map(lambda x, y: x * (1 - tau) + y * tau, ts.target_q_params,
                                                     q_params)
            metrics = {"critic_loss": critic_loss_value, "actor_loss": actor_loss_value,
                       "alpha_loss": alpha_loss_value, "alpha": jp.exp(alpha_params)}
            ts = TrainingState(
                policy_optimizer_state=policy_optimizer_state, policy_params=policy_params,
                q_optimizer_state=q_optimizer_state, q_params=q_params, target_q_params=target_q_params,
                gradient_steps=ts.gradient_steps + 1, env_steps=ts.env_steps,
                alpha_optimizer_state=alpha_optimizer_state, alpha_params=alpha_params,
                normalizer_params=ts.normalizer_params)
            return (ts, key), metrics

        def get_experience(normalizer_params, policy_params, env_state, buffer_state: ReplayState, key):
            policy = make_policy((normalizer_params, policy_params))
            env_state, transitions = acting.actor_step(train_env, env_state, policy, key, extra_fields=("truncation",))
            normalizer_params = running_statistics.update(normalizer_params, transitions.observation,
                                                          pmap_axis_name=None)
            return normalizer_params, env_state, replay.insert(buffer_state, transitions)

        # jit: the prefill and the training steps call one traced function (the physics is traced once).
        @jax.jit
        def experience_step(ts, env_state, buffer_state, key):
            normalizer_params, env_state, buffer_state = get_experience(
                ts.normalizer_params, ts.policy_params, env_state, buffer_state, key)
            ts = ts.replace(normalizer_params=normalizer_params,
                            env_steps=ts.env_steps + self.env_steps_per_actor_step)
            return ts, env_state, buffer_state

        def training_step(carry, _):
            ts, env_state, buffer_state, key = carry
            key, new_key = jax.random.split(key)
            experience_key, training_key = jax.random.split(key)
            ts, env_state, buffer_state = experience_step(ts, env_state, buffer_state, experience_key)
            buffer_state, transitions = replay.sample(buffer_state)
            # grad_updates_per_step minibatches of batch_size, one SGD step each.
            transitions = jax.tree_util.tree_map(
                lambda x: jp.reshape(x, (hp.grad_updates_per_step, -1) + x.shape[1:]), transitions)
            (ts, _), metrics = jax.lax.scan(sgd_step, (ts, training_key), transitions)
            metrics["buffer_current_size"] = replay.size(buffer_state)
            return (ts, env_state, buffer_state, new_key), metrics

        def prefill_step(carry, _):
            ts, env_state, buffer_state, key = carry
            key, new_key = jax.random.split(key)
            ts, env_state, buffer_state = experience_step(ts, env_state, buffer_state, key)
            return (ts, env_state, buffer_state, new_key), ()

        def epoch(carry, _):
            ts, env_state, buffer_state, local_key = carry
            epoch_key, local_key = jax.random.split(local_key)
            device_key = jax.random.split(epoch_key, 1)[0]  # sac.train splits per local device
            (ts, env_state, buffer_state, _), metrics = jax.lax.scan(
                training_step, (ts, env_state, buffer_state, device_key), (), length=self.training_steps_per_epoch)
            metrics = jax.tree_util.tree_map(jp.mean, metrics)
            return (ts, env_state, buffer_state, local_key), ((ts.normalizer_params, ts.policy_params), metrics)

        def initial_state():
            """The state before the prefill, and (normaliser, policy) to evaluate there."""
            ts = self.initial_state(network, keys, obs_size)
            buffer_state = replay.init(keys["buffer"])
            first = jax.tree_util.tree_map(jp.asarray, (ts.normalizer_params, ts.policy_params))
            return ts, env_state, buffer_state, first

        def prefill(ts, env_state, buffer_state):
            (ts, env_state, buffer_state, _), _ = jax.lax.scan(
                prefill_step, (ts, env_state, buffer_state, keys["prefill"]), (), length=self.prefill_actor_steps)
            return ts, env_state, buffer_state

        return env, make_policy, epoch, initial_state, prefill, keys

    def start(self, inputs: CandidateInputs):
        """(state after the replay prefill, before the first epoch; (normaliser, policy) before the prefill:
        the step-0 curve point's parameters, where sac.train evaluates first)."""
        _, _, _, initial_state, prefill, keys = self._parts(inputs)
        ts, env_state, buffer_state, first = initial_state()
        ts, env_state, buffer_state = prefill(ts, env_state, buffer_state)
        return SACState(ts=ts, env_state=env_state, buffer_state=buffer_state, local_key=keys["local"],
                        epoch=jp.zeros((), jp.int32)), first

    def segment(self, inputs: CandidateInputs, state: SACState, epochs: jax.Array):
        """`epochs` (traced: one executable for any count) epochs from `state`: (state, (snapshots, metrics)) in
        rows state.epoch ... of fixed (self.epochs, ...) buffers (segments.epoch_loop)."""
        _, _, epoch, _, _, _ = self._parts(inputs)
        (ts, env_state, buffer_state, local_key), outs = segments.epoch_loop(
            epoch, (state.ts, state.env_state, state.buffer_state, state.local_key), state.epoch, epochs, self.epochs)
        return (SACState(ts=ts, env_state=env_state, buffer_state=buffer_state, local_key=local_key,
                         epoch=state.epoch + epochs), outs)

    def evaluate(self, inputs: CandidateInputs, params, point: jax.Array, kind: jax.Array):
        """One evaluation run (segments.evaluation_run) with inference `params` (normaliser, policy)."""
        env, make_policy, _, _, _, _ = self._parts(inputs)
        return evaluation_run(env, make_policy, self.hp, inputs.seed, params, point, kind)

    @staticmethod
    def inference_params(state: SACState):
        return (state.ts.normalizer_params, state.ts.policy_params)

    @staticmethod
    def outputs(state: SACState, evaluations: EvaluationRuns, losses) -> SACOutputs:
        ts = state.ts
        return SACOutputs(normalizer=ts.normalizer_params, policy=ts.policy_params, alpha=jp.exp(ts.alpha_params),
                          env_steps=ts.env_steps, gradient_steps=ts.gradient_steps, evaluations=evaluations,
                          losses=losses)

    def train(self, inputs: CandidateInputs) -> SACOutputs:
        env, make_policy, epoch, initial_state, prefill, keys = self._parts(inputs)
        ts, env_state, buffer_state, first = initial_state()
        ts, env_state, buffer_state = prefill(ts, env_state, buffer_state)
        (ts, _, _, _), (snapshots, losses) = jax.lax.scan(
            epoch, (ts, env_state, buffer_state, keys["local"]), (), length=self.epochs)

        evaluations = evaluation_runs(env, make_policy, self.hp, inputs.seed, first, snapshots, self.eval_batch)
        return SACOutputs(normalizer=ts.normalizer_params, policy=ts.policy_params, alpha=jp.exp(ts.alpha_params),
                          env_steps=ts.env_steps, gradient_steps=ts.gradient_steps, evaluations=evaluations,
                          losses=losses)
