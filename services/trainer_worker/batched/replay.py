"""A fixed-size ring replay buffer as a pure JAX state, for the batched SAC program (vmapped over candidates).

brax's `UniformSamplingQueue` (brax/training/replay_buffers.py) keeps the last `capacity`
transitions in chronological order: once full, every insert `jnp.roll`s the whole buffer to drop the
oldest rows. Under `vmap` its `lax.cond` becomes a `select`, so the roll (a copy of every
candidate's whole buffer) would run on every environment step. This buffer stores the same
transitions in a ring instead (insert at `inserted mod capacity`, overwriting the oldest) and
samples *the same transitions brax's would for the same key*: brax draws
`idx = randint(key, (batch,), 0, size)` into its chronological rows, and row `idx` of brax's buffer
is ring row `(oldest + idx) mod capacity`. The buffer key is split exactly as brax splits it. So
the training is brax's, and only the memory layout differs (tests/batched/test_sac_program.py
checks this against brax's own buffer).

Transitions are flattened to float32 rows with `jax.flatten_util.ravel_pytree`, as brax does.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jp
from jax import flatten_util


class ReplayState(NamedTuple):
    data: jax.Array  # (capacity, row_size) flattened transitions
    inserted: jax.Array  # () int32: rows inserted so far (all time); the next row goes to inserted % capacity
    key: jax.Array  # sampling key, split once per sample as brax's UniformSamplingQueue does


class RingReplay:
    """`init(key)`, `insert(state, samples)`, `sample(state) -> (state, samples)`, `size(state)`: pure functions."""

    def __init__(self, capacity: int, dummy_sample: Any, sample_batch_size: int):
        if capacity < 1 or sample_batch_size < 1:
            raise ValueError(f"a replay buffer needs capacity >= 1 and sample_batch_size >= 1, got capacity = "
                             f"{capacity}, sample_batch_size = {sample_batch_size}")
        flat, unflatten = flatten_util.ravel_pytree(dummy_sample)
        self.capacity = int(capacity)
        self.row_size = int(flat.shape[0])
        self.dtype = flat.dtype
        self.sample_batch_size = int(sample_batch_size)
        self._flatten = jax.vmap(lambda x: flatten_util.ravel_pytree(x)[0])
        self._unflatten = jax.vmap(unflatten)

    @property
    def nbytes(self) -> int:
        """Bytes of one buffer's data array."""
        return self.capacity * self.row_size * jp.dtype(self.dtype).itemsize

    def init(self, key: jax.Array) -> ReplayState:
        return ReplayState(data=jp.zeros((self.capacity, self.row_size), self.dtype),
                           inserted=jp.zeros((), jp.int32), key=key)

    def size(self, state: ReplayState) -> jax.Array:
        """Transitions held (the filled part): min(inserted, capacity)."""
        return jp.minimum(state.inserted, self.capacity)

    def insert(self, state: ReplayState, samples: Any) -> ReplayState:
        """Insert a batch (leading axis); past capacity the oldest rows are overwritten."""
        rows = self._flatten(samples)
        n = rows.shape[0]
        if n > self.capacity:
            raise ValueError(f"cannot insert {n} transitions at once into a replay buffer of capacity {self.capacity}")
        positions = (state.inserted + jp.arange(n, dtype=jp.int32)) % self.capacity
        return state._replace(data=state.data.at[positions].set(rows.astype(self.dtype)),
                              inserted=state.inserted + n)

    def sample(self, state: ReplayState) -> tuple[ReplayState, Any]:
        """`sample_batch_size` transitions drawn uniformly with replacement from the filled part (the caller
        makes sure it is not empty: the SAC program prefills it first)."""
        key, sample_key = jax.random.split(state.key)
        size = self.size(state)
        # brax's index into its chronological buffer, mapped to the ring row holding that transition.
        idx = jax.random.randint(sample_key, (self.sample_batch_size,), minval=0, maxval=size)
        oldest = (state.inserted - size) % self.capacity
        batch = jp.take(state.data, (oldest + idx) % self.capacity, axis=0)
        return state._replace(key=key), self._unflatten(batch)
