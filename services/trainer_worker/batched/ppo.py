"""Brax's PPO as one pure function of a candidate's traced inputs, to be vmapped over candidates.

`PPOProgram(template, hp, table).train(inputs)` trains and evaluates one candidate: no Python
state, no host callbacks, no design or seed baked in as a constant. `jax.jit(jax.vmap(train))`
then trains K candidates at once (services.trainer_worker.batched.runner).

The algorithm is brax 0.14.2's `ppo.train` (brax/training/agents/ppo/train.py) with the arguments
the reference trainer passes (services/trainer_worker/training.py), step for step: the same key
derivation from the seed, the same env wrappers (`envs.training.wrap`: vmap, episode length with
truncation, auto-reset), `acting.generate_unroll`, the same networks
(`ppo_networks.make_ppo_networks`), loss (`ppo_losses.compute_ppo_loss`: GAE, clipping, entropy,
reward scaling), optimiser (`optax.adam`), observation statistics (`running_statistics.update`
before the SGD epochs), minibatch shuffling, epoch arithmetic and env-step counter. Loss options
the reference leaves at brax's defaults are read from `ppo.train`'s own signature, so they cannot
drift apart. Differences (all in docs/batched-training.md): no `pmap` (one device; brax's pmean over
one device is the identity), and the evaluation runs are done after training, from parameter
snapshots taken where the reference evaluates (same parameters, same keys, same protocol).
"""

from __future__ import annotations

import functools
import inspect
from typing import Any, NamedTuple

import jax
import jax.numpy as jp
import optax

from services.trainer_worker import brax_compat
from services.trainer_worker.batched import segments
from services.trainer_worker.batched.candidate_env import candidate_env
from services.trainer_worker.batched.evaluate import EvaluationRuns, evaluation_program, evaluation_runs
from services.trainer_worker.batched.reward_dispatch import RewardTable
from services.trainer_worker.batched.segments import evaluation_run
from services.trainer_worker.hyperparams import PPOHyperparams
from shared.envs.codesign_env import CoDesignEnv

__all__ = ["CandidateInputs", "EvaluationRuns", "PPOOutputs", "PPOProgram", "PPOState", "evaluation_program"]


class CandidateInputs(NamedTuple):
    """One candidate's traced inputs (stacked over candidates, each leaf gains a leading axis)."""

    sys: Any  # brax.base.System of the design
    init_q: jax.Array  # (nq,) initial pose
    reward_index: jax.Array  # () int32: slot of the candidate's reward program in the RewardTable
    seed: jax.Array  # () int32: the job's seed


class PPOState(NamedTuple):
    """The whole training state between two epochs (a segment boundary): what a checkpoint holds."""

    ts: dict[str, Any]  # optimiser state, network parameters, normaliser, UInt64 env-step counter
    env_state: Any  # the training envs (brax State of num_envs worlds, auto-reset wrapper state)
    local_key: jax.Array  # the key the next epoch splits
    epoch: jax.Array  # () int32: epochs done


class PPOOutputs(NamedTuple):
    normalizer: Any  # running_statistics.RunningStatisticsState
    policy: Any
    value: Any
    env_steps: Any  # brax types.UInt64
    evaluations: EvaluationRuns  # curve points 0..P-1, then the stochastic and the deterministic run
    losses: dict[str, jax.Array]  # per epoch means of brax's loss metrics


def _brax_ppo_defaults() -> dict[str, Any]:
    from brax.training.agents.ppo import train as ppo

    return {name: p.default for name, p in inspect.signature(ppo.train).parameters.items()
            if p.default is not inspect.Parameter.empty}


# What this module implements of brax's options; the reference passes none of them, so brax's
# defaults must be these (checked when a program is built).
_FIXED_DEFAULTS = {
    "max_grad_norm": None, "bootstrap_on_timeout": False, "learning_rate_schedule": None,
    "use_distributional_critic": False, "clipping_epsilon_value": None, "num_resets_per_eval": 0,
    "augment_pixels": False, "vision": False, "log_training_metrics": False, "randomization_fn": None,
}


class PPOProgram:
    """The pure training function of one (task template, hyperparameters, reward table)."""

    def __init__(self, template: CoDesignEnv, hp: PPOHyperparams, table: RewardTable,
                 eval_batch: int | None = None):
        defaults = _brax_ppo_defaults()
        changed = {k: defaults.get(k) for k, v in _FIXED_DEFAULTS.items() if defaults.get(k, v) != v}
        if changed:
            raise RuntimeError(f"brax's ppo.train defaults changed ({changed}); the batched trainer implements "
                               f"{ {k: _FIXED_DEFAULTS[k] for k in changed} } — update batched/ppo.py")
        if (hp.batch_size * hp.num_minibatches) % hp.num_envs:
            raise ValueError(f"batch_size * num_minibatches = {hp.batch_size * hp.num_minibatches} must be a "
                             f"multiple of num_envs = {hp.num_envs}")
        self.template, self.hp, self.table = template, hp, table
        self.defaults = defaults
        self.eval_batch = eval_batch
        self.env_steps_per_training_step = hp.env_steps_per_training_step
        self.epochs = max(hp.num_evals - 1, 1)  # brax's num_evals_after_init
        self.training_steps_per_epoch = -(-hp.num_timesteps // (self.epochs * self.env_steps_per_training_step))
        self.curve_points = self.epochs + 1

    @property
    def total_env_steps(self) -> int:
        return self.epochs * self.training_steps_per_epoch * self.env_steps_per_training_step

    def curve_steps(self) -> list[int]:
        per_epoch = self.training_steps_per_epoch * self.env_steps_per_training_step
        return [i * per_epoch for i in range(self.curve_points)]

    # ---- pieces (also used by tests/batched to check them against brax) ----------------------------
    @staticmethod
    def keys(seed: jax.Array) -> dict[str, jax.Array]:
        """The keys ppo.train derives from its seed (process 0, one device)."""
        key = jax.random.PRNGKey(seed)
        global_key, local_key = jax.random.split(key)
        local_key = jax.random.fold_in(local_key, 0)
        local_key, key_env, key_eval = jax.random.split(local_key, 3)
        key_policy, key_value = jax.random.split(global_key)
        return {"local": local_key, "env": key_env, "eval": key_eval, "policy": key_policy, "value": key_value}

    def network(self, obs_shape: tuple[int, ...], action_size: int):
        """brax's default PPO networks (policy 4 x 32, value 5 x 256, swish), as ppo.train builds them."""
        from brax.training.acme import running_statistics
        from brax.training.agents.ppo import networks as ppo_networks

        normalize = running_statistics.normalize if self.hp.normalize_observations else (lambda x, y: x)
        return ppo_networks.make_ppo_networks(obs_shape, action_size, preprocess_observations_fn=normalize)

    @staticmethod
    def initial_params(network, keys: dict[str, jax.Array]):
        from brax.training.agents.ppo import losses as ppo_losses

        return ppo_losses.PPONetworkParams(policy=network.policy_network.init(keys["policy"]),
                                           value=network.value_network.init(keys["value"]))

    # ---- the pure function, and its segments ----------------------------------------------------------
    def _parts(self, inputs: CandidateInputs):
        """The candidate's env, networks and epoch function (traced per call; no state of their own)."""
        from brax import envs
        from brax.training import acting, gradients, types
        from brax.training.acme import running_statistics, specs
        from brax.training.agents.ppo import losses as ppo_losses
        from brax.training.agents.ppo import networks as ppo_networks

        hp, d = self.hp, self.defaults
        env = candidate_env(self.template, inputs.sys, inputs.init_q, self.table.dispatcher(inputs.reward_index))
        train_env = envs.training.wrap(brax_compat.keep_metric_keys(env), episode_length=hp.episode_length,
                                       action_repeat=hp.action_repeat)

        keys = self.keys(inputs.seed)
        env_state = train_env.reset(jax.random.split(keys["env"], hp.num_envs))
        network = self.network(env_state.obs.shape[1:], env.action_size)
        make_policy = ppo_networks.make_inference_fn(network)
        optimizer = optax.adam(learning_rate=hp.learning_rate)
        loss_fn = functools.partial(
            ppo_losses.compute_ppo_loss, ppo_network=network, entropy_cost=hp.entropy_cost,
            discounting=hp.discounting, reward_scaling=hp.reward_scaling, gae_lambda=d["gae_lambda"],
            clipping_epsilon=d["clipping_epsilon"], normalize_advantage=d["normalize_advantage"],
            vf_coefficient=d["vf_loss_coefficient"], clipping_epsilon_value=d["clipping_epsilon_value"],
            use_distributional_critic=d["use_distributional_critic"])
        loss_and_grad = gradients.loss_and_pgrad(loss_fn, pmap_axis_name=None, has_aux=True)
        num_minibatches, unroll_length = hp.num_minibatches, hp.unroll_length

        def minibatch_step(carry, data, normalizer_params):
            optimizer_state, params, key = carry
            key, key_loss = jax.random.split(key)
            (_, metrics), grads = loss_and_grad(params, normalizer_params, data, key_loss)
            metrics["learning_rate"] = jp.array(hp.learning_rate)
            updates, optimizer_state = optimizer.update(grads, optimizer_state)
            params = optax.apply_updates(params, updates)
            return (optimizer_state, params, key), metrics

        def sgd_step(carry, _, data, normalizer_params):
            optimizer_state, params, key = carry
            key, key_perm, key_grad = jax.random.split(key, 3)

            def convert(x):
                x = jax.random.permutation(key_perm, x)
                return jp.reshape(x, (num_minibatches, -1) + x.shape[1:])

            shuffled = jax.tree_util.tree_map(convert, data)
            (optimizer_state, params, _), metrics = jax.lax.scan(
                functools.partial(minibatch_step, normalizer_params=normalizer_params),
                (optimizer_state, params, key_grad), shuffled, length=num_minibatches)
            return (optimizer_state, params, key), metrics

        def training_step(carry, _):
            ts, state, key = carry
            key_sgd, key_unroll, new_key = jax.random.split(key, 3)
            policy = make_policy((ts["normalizer"], ts["params"].policy, ts["params"].value))

            def unroll(carry, _):
                current_state, current_key = carry
                current_key, next_key = jax.random.split(current_key)
                next_state, data = acting.generate_unroll(
                    train_env, current_state, policy, current_key, unroll_length,
                    extra_fields=("truncation", "episode_metrics", "episode_done"))
                return (next_state, next_key), data

            (state, _), data = jax.lax.scan(unroll, (state, key_unroll), (),
                                            length=hp.batch_size * num_minibatches // hp.num_envs)
            data = jax.tree_util.tree_map(lambda x: jp.swapaxes(x, 1, 2), data)
            data = jax.tree_util.tree_map(lambda x: jp.reshape(x, (-1,) + x.shape[2:]), data)
            normalizer = running_statistics.update(ts["normalizer"], data.observation, pmap_axis_name=None,
                                                   until_count=d["normalize_until_count"])
            (optimizer_state, params, _), metrics = jax.lax.scan(
                functools.partial(sgd_step, data=data, normalizer_params=normalizer),
                (ts["optimizer"], ts["params"], key_sgd), (), length=hp.num_updates_per_batch)
            ts = {"optimizer": optimizer_state, "params": params, "normalizer": normalizer,
                  "env_steps": ts["env_steps"] + self.env_steps_per_training_step}
            return (ts, state, new_key), metrics

        def epoch(carry, _):
            ts, state, local_key = carry
            epoch_key, local_key = jax.random.split(local_key)
            device_key = jax.random.split(epoch_key, 1)[0]  # ppo.train splits per local device
            (ts, state, _), metrics = jax.lax.scan(training_step, (ts, state, device_key), (),
                                                   length=self.training_steps_per_epoch)
            metrics = jax.tree_util.tree_map(jp.mean, metrics)
            return (ts, state, local_key), ((ts["normalizer"], ts["params"].policy), metrics)

        def initial_state() -> PPOState:
            init_params = self.initial_params(network, keys)
            obs_spec = specs.Array(env_state.obs.shape[-1:], jp.dtype("float32"))
            ts = {"optimizer": optimizer.init(init_params), "params": init_params,
                  "normalizer": running_statistics.init_state(obs_spec, std_eps=d["normalize_observations_std_eps"],
                                                              mode=d["normalize_observations_mode"]),
                  "env_steps": types.UInt64(hi=0, lo=0)}
            return PPOState(ts=ts, env_state=env_state, local_key=keys["local"], epoch=jp.zeros((), jp.int32))

        return env, make_policy, epoch, initial_state

    def start(self, inputs: CandidateInputs):
        """(the training state before the first epoch, (normaliser, policy) of the step-0 curve point)."""
        state = self._parts(inputs)[3]()
        return state, jax.tree_util.tree_map(jp.asarray, self.inference_params(state))

    def segment(self, inputs: CandidateInputs, state: PPOState, epochs: jax.Array):
        """`epochs` (traced: one executable for any count) epochs from `state`: (state, (snapshots, losses)), the
        (normaliser, policy) after each epoch and the per-epoch loss means in rows state.epoch ... of fixed
        (self.epochs, ...) buffers. K calls of one epoch equal one call of K, bit for bit."""
        _, _, epoch, _ = self._parts(inputs)
        (ts, env_state, local_key), outs = segments.epoch_loop(
            epoch, (state.ts, state.env_state, state.local_key), state.epoch, epochs, self.epochs)
        return PPOState(ts=ts, env_state=env_state, local_key=local_key, epoch=state.epoch + epochs), outs

    def evaluate(self, inputs: CandidateInputs, params, point: jax.Array, kind: jax.Array):
        """One evaluation run of the protocol with inference `params` (normaliser, policy): `kind` 0 = curve
        point `point` (stochastic), 1 = the final stochastic run, 2 = the final deterministic run."""
        env, make_policy, _, _ = self._parts(inputs)
        return evaluation_run(env, make_policy, self.hp, inputs.seed, params, point, kind)

    def outputs(self, state: PPOState, evaluations: EvaluationRuns, losses) -> PPOOutputs:
        ts = state.ts
        return PPOOutputs(normalizer=ts["normalizer"], policy=ts["params"].policy, value=ts["params"].value,
                          env_steps=ts["env_steps"], evaluations=evaluations, losses=losses)

    @staticmethod
    def inference_params(state: PPOState):
        return (state.ts["normalizer"], state.ts["params"].policy)

    def train(self, inputs: CandidateInputs) -> PPOOutputs:
        env, make_policy, epoch, initial_state = self._parts(inputs)
        state = initial_state()
        ts = state.ts
        first = jax.tree_util.tree_map(jp.asarray, (ts["normalizer"], ts["params"].policy))
        (ts, _, _), (snapshots, losses) = jax.lax.scan(epoch, (ts, state.env_state, state.local_key), (),
                                                       length=self.epochs)

        evaluations = evaluation_runs(env, make_policy, self.hp, inputs.seed, first, snapshots, self.eval_batch)
        return PPOOutputs(normalizer=ts["normalizer"], policy=ts["params"].policy, value=ts["params"].value,
                          env_steps=ts["env_steps"], evaluations=evaluations, losses=losses)
