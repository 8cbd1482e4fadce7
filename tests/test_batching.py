"""CPU batch cap and chunked maps (envs/batching.py): chunking never changes a row's result."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import batching


@jax.jit
def _per_key(keys):
    draw = jax.vmap(lambda k: jax.random.uniform(k, (3,)))(keys)
    return {"x": draw, "n": jnp.full(keys.shape[0], keys.shape[0])}


def test_chunks_give_every_row_its_unchunked_result():
    keys = jax.random.split(jax.random.PRNGKey(0), 7)
    whole = _per_key(keys)
    for batch in (1, 3, 7, 10):
        got = batching.map_chunks(_per_key, keys, batch)
        np.testing.assert_array_equal(got["x"], whole["x"])
        assert got["x"].shape == (7, 3)
        # each call saw at most `batch` rows, all of one shape (padding, then trimming)
        assert (np.asarray(got["n"]) == min(batch, 7)).all()


def test_cpu_batches_capped():
    assert jax.default_backend() == "cpu"
    assert batching.max_batch(8) == 8
    assert batching.max_batch(400) == batching.CPU_MAX_BATCH == 32


def test_per_lane_makes_constants_per_lane_and_keeps_values():
    """A constant tied to a per-lane key is itself per-lane under the vmap (vmap refuses to
    return it unmapped), which is what lets a loop's batching rule see the final carry at
    once; the values are untouched."""
    tree = {"zero": jnp.zeros(()), "flag": jnp.ones((2,), bool), "n": jnp.arange(3)}
    for keys in (jax.random.split(jax.random.PRNGKey(0), 3),
                 jax.random.split(jax.random.key(0), 3)):
        out = jax.vmap(lambda k: batching.per_lane(tree, k))(keys)
        for name, x in tree.items():
            np.testing.assert_array_equal(out[name], np.broadcast_to(x, (3,) + x.shape))
        jax.vmap(lambda k: tree, out_axes=None)(keys)  # a plain constant stays unmapped
        with pytest.raises(ValueError, match="out_axes"):
            jax.vmap(lambda k: batching.per_lane(tree, k), out_axes=None)(keys)
