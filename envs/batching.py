"""How many envs one program may vmap on this backend.

jaxlib 0.10's CPU LAPACK kernels (what pip gives for Python 3.11) split a batched Cholesky
(MJX's Newton solver factors one 26x26 matrix per env) over XLA's intra-op thread pool once
batch x n^3/3 >= 2e5 flop, and wait for the pieces on a worker of that same pool. Two such
factorisations running at once (say a step and an auto-reset's forward pass) then hold both
workers of a 2-core machine and the process hangs for good (gdb: both pool threads in
`BlockingCounter::Wait` under `lapack_spotrf_ffi`). For this scene that starts at 35 envs,
so CPU programs stay at 32. jaxlib 0.11's open-source build (the GPU image) serialises those
calls, per its source.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

CPU_MAX_BATCH = 32


def max_batch(n: int) -> int:
    """`n` on an accelerator, at most `CPU_MAX_BATCH` on the CPU."""
    return n if jax.default_backend() != "cpu" else min(int(n), CPU_MAX_BATCH)


def map_chunks(fn, keys, batch: int):
    """`fn(keys[i:i + batch])` over all rows, concatenated (pytree leaves on axis 0). The
    last chunk is padded with the first keys so that one shape compiles. For a row-wise
    `fn` (a vmap over keys) every row gets the result an unchunked call would give it."""
    n = keys.shape[0]
    if n <= batch:
        return fn(keys)
    pad = -n % batch
    padded = jnp.concatenate([keys, keys[:pad]]) if pad else keys
    parts = [fn(padded[i:i + batch]) for i in range(0, n + pad, batch)]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs)[:n], *parts)


def per_lane(tree, ref):
    """`tree` with every leaf made data-dependent on `ref` (values unchanged; XLA drops the
    selects). Under a vmap, a loop carry that starts as a constant (a fresh state's zero
    velocities and reward, a step count, a running sum) but turns per-lane in the body makes
    the `scan`/`while_loop` batching rule trace the whole body again with the corrected
    carry: for a body holding the MJX step, cameras and agent updates that doubles seconds
    of tracing. Tie the initial carry to a per-lane value (a key, a counter) instead."""
    ref = jnp.ravel(jax.random.key_data(ref) if jax.dtypes.issubdtype(
        getattr(ref, "dtype", None), jax.dtypes.prng_key) else jnp.asarray(ref))[0]
    flag = ref == ref  # always true, but one value per lane
    return jax.tree.map(lambda x: jnp.where(flag, x, x), tree)


__all__ = ["CPU_MAX_BATCH", "map_chunks", "max_batch", "per_lane"]
