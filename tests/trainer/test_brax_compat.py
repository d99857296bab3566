"""The compatibility layer that lets brax 0.14.2's training run on current JAX."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import jax
import jax.numpy as jp
import numpy as np

from services.trainer_worker import brax_compat


def test_install_provides_the_removed_function_once():
    assert brax_compat.install() is True
    assert brax_compat.install() is True  # idempotent
    assert jax.device_put_replicated is brax_compat.device_put_replicated
    assert brax_compat.is_installed()


def test_replicated_tree_has_a_device_axis_and_feeds_pmap_like_brax_does():
    brax_compat.install()
    tree = {"w": jp.arange(6.0).reshape(2, 3), "step": jp.asarray(7, dtype=jp.uint32)}
    out = jax.device_put_replicated(tree, jax.local_devices()[:1])
    assert out["w"].shape == (1, 2, 3) and out["step"].shape == (1,) and out["step"].dtype == jp.uint32
    # brax's _unpmap reads the first shard and squeezes the device axis.
    np.testing.assert_array_equal(out["w"].addressable_shards[0].data.squeeze(0), tree["w"])
    summed = jax.pmap(lambda t: t["w"].sum() + t["step"], axis_name="i")(out)
    np.testing.assert_allclose(np.asarray(summed), [22.0])


def test_replicates_over_several_devices():
    # Device count is fixed per process, so the two-device case runs in a child.
    code = textwrap.dedent("""
        import os
        os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
        import jax, jax.numpy as jp
        from services.trainer_worker import brax_compat
        brax_compat.install()
        out = jax.device_put_replicated(jp.arange(3.0), jax.local_devices())
        assert out.shape == (2, 3), out.shape
        assert sorted(s.device.id for s in out.addressable_shards) == [0, 1]
        total = jax.pmap(lambda x: jax.lax.psum(x.sum(), "i"), axis_name="i")(out)
        print(list(map(float, total)))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[6.0, 6.0]"


def test_keep_metric_keys_preserves_keys_the_evaluator_adds():
    from brax.envs.base import Env, State

    class Fresh(Env):
        """Builds a fresh metrics dict every step, as CoDesignEnv does."""

        observation_size = 1
        action_size = 1
        backend = "mjx"

        def reset(self, rng):
            return State(None, jp.zeros(1), jp.zeros(()), jp.zeros(()), {"distance_2d": jp.zeros(())}, {})

        def step(self, state, action):
            return state.replace(metrics={"distance_2d": jp.ones(())}, reward=jp.ones(()))

    env = brax_compat.keep_metric_keys(Fresh())
    state = env.reset(jax.random.PRNGKey(0))
    state.metrics["reward"] = jp.asarray(5.0)  # what brax's EvalWrapper does at reset
    stepped = env.step(state, jp.zeros(1))
    assert set(stepped.metrics) == {"distance_2d", "reward"}
    assert float(stepped.metrics["distance_2d"]) == 1.0
    assert set(Fresh().step(state, jp.zeros(1)).metrics) == {"distance_2d"}  # the failure the wrapper fixes
