"""CPU batch cap and chunked maps (envs/batching.py): chunking never changes a row's result."""

import jax
import jax.numpy as jnp
import numpy as np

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
