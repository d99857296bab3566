"""Policy parameters on disk (flax msgpack: no pickle, safe to load) and back to an inference function.

Only the inference parameters are stored: (observation normaliser state, policy network params),
the first two entries of what brax's PPO and SAC return, which is all their `make_policy` reads.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import shared.quiet_imports  # noqa: F401  (must run before brax and mujoco.mjx are imported)

# isort: split
import flax.serialization
import jax
import jax.numpy as jp

from services.trainer_worker.result import PolicyInfo

# brax's default network sizes (we pass no network_factory arguments), recorded with every policy.
PPO_NETWORK = {"policy_hidden_layer_sizes": [32, 32, 32, 32], "value_hidden_layer_sizes": [256] * 5}
SAC_NETWORK = {"hidden_layer_sizes": [256, 256]}


def network_config(algorithm: str) -> dict[str, list[int]]:
    return dict(PPO_NETWORK if algorithm == "ppo" else SAC_NETWORK)


def policy_bytes(params) -> bytes:
    """Serialise (normaliser, policy) of brax's returned params."""
    inference = jax.device_get((params[0], params[1]))
    return flax.serialization.msgpack_serialize(flax.serialization.to_state_dict(
        {"normalizer": inference[0], "policy": inference[1]}))


def _networks(info: PolicyInfo):
    from brax.training import types
    from brax.training.acme import running_statistics

    normalize = running_statistics.normalize if info.normalize_observations else types.identity_observation_preprocessor
    if info.algorithm == "ppo":
        from brax.training.agents.ppo import networks as ppo_networks

        net = ppo_networks.make_ppo_networks(
            info.observation_size, info.action_size, preprocess_observations_fn=normalize,
            policy_hidden_layer_sizes=tuple(info.network["policy_hidden_layer_sizes"]),
            value_hidden_layer_sizes=tuple(info.network["value_hidden_layer_sizes"]))
        return net, ppo_networks.make_inference_fn(net)
    from brax.training.agents.sac import networks as sac_networks

    net = sac_networks.make_sac_networks(info.observation_size, info.action_size,
                                         preprocess_observations_fn=normalize,
                                         hidden_layer_sizes=tuple(info.network["hidden_layer_sizes"]))
    return net, sac_networks.make_inference_fn(net)


def load_policy(path: str | Path, info: PolicyInfo) -> tuple[Callable, tuple]:
    """(make_policy, params) for a stored policy: `make_policy(params, deterministic)(obs, key) -> (action, extras)`."""
    from brax.training.acme import running_statistics, specs

    net, make_policy = _networks(info)
    template = {
        "normalizer": running_statistics.init_state(specs.Array((info.observation_size,), jp.dtype("float32"))),
        "policy": net.policy_network.init(jax.random.PRNGKey(0)),
    }
    restored = flax.serialization.from_state_dict(
        template, flax.serialization.msgpack_restore(Path(path).read_bytes()))
    return make_policy, (restored["normalizer"], restored["policy"])


def load_inference_fn(artifact_dir: str | Path, deterministic: bool = True) -> Callable:
    """`policy(obs, key) -> action` of a completed candidate directory."""
    from services.trainer_worker import artifacts

    result = artifacts.read_result(artifact_dir)
    if result is None:
        raise FileNotFoundError(f"{artifact_dir} holds no completed candidate ({artifacts.RESULT} missing)")
    make_policy, params = load_policy(Path(artifact_dir) / result.policy.file, result.policy)
    policy = make_policy(params, deterministic=deterministic)
    return lambda obs, key: policy(obs, key)[0]
