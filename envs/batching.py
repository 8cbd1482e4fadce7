"""How many envs one program may vmap on this backend.

jaxlib 0.10's CPU LAPACK kernels (what pip gives for Python 3.11) split a batched Cholesky
(MJX's Newton solver factors one 26x26 matrix per env) over XLA's intra-op thread pool once
batch x n^3/3 >= 2e5 flop, and wait for the pieces on a worker of that same pool. Two such
factorisations running at once (say a step and an auto-reset's forward pass) then hold both
workers of a 2-core machine and the process hangs for good (gdb: both pool threads in
`BlockingCounter::Wait` under `lapack_spotrf_ffi`). For this scene that starts at 35 envs.
jaxlib 0.11's open-source build (the GPU image) serialises those calls, per its source.

The fix: the pool gets more workers than factorisations can run at once. jax's CPU client
sizes it from `PJRT_NPROC` (else `NPROC`, else the core count) when it is created, so
`import envs` sets `PJRT_NPROC` to max(cores + 2, 4) unless the user set one. Measured on a
2-core VM (jaxlib 0.10.2, 2026-12-18): `jax.vmap(env.step)` of valve_pose_a at 128 envs hung
(still silent after 400 s, with or without `--xla_cpu_multi_thread_eigen=false`); with a
pool of 3, 4 or 8 it ran at 128 envs (3 steps, 31-34 s with the compile), with 4 and 8 at
1,024 too. More workers than cores cost speed: a 16-env step took 27.6 / 29.8 / 34.8 ms
with pools of 2 / 4 / 8, hence 4 on 2 cores, not more. Physics is unchanged (the same
kernels). Where jax's CPU client already existed before `import envs` with a smaller pool,
`max_batch` keeps programs at `CPU_MAX_BATCH` and `pool_is_safe()` says so.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp

CPU_MAX_BATCH = 32
CPU_POOL_MIN = 4  # intra-op workers from which the deadlock above did not form here


def _pool_threads() -> int:
    for var in ("PJRT_NPROC", "NPROC"):
        if os.environ.get(var, "").strip().isdigit():
            return int(os.environ[var])
    return os.cpu_count() or 1


_POOL = [None]  # the CPU client's pool size, once configure_cpu_pool has run


def configure_cpu_pool() -> int:
    """Sets `PJRT_NPROC` to max(cores + 2, CPU_POOL_MIN) if jax's CPU client does not exist
    yet and the user set neither it nor `NPROC`; -> the pool size the client has or will
    have. Called by `import envs`, before anything else of ours touches jax."""
    if _POOL[0] is None:
        if not jax._src.xla_bridge.backends_are_initialized() and not any(
                os.environ.get(v, "").strip() for v in ("PJRT_NPROC", "NPROC")):
            os.environ["PJRT_NPROC"] = str(max((os.cpu_count() or 1) + 2, CPU_POOL_MIN))
        _POOL[0] = _pool_threads()
    return _POOL[0]


def pool_is_safe() -> bool:
    """True when the CPU client's thread pool cannot deadlock on batched factorisations."""
    return configure_cpu_pool() >= CPU_POOL_MIN


def max_batch(n: int) -> int:
    """`n`, except on a CPU whose thread pool is too small (`pool_is_safe`): at most
    `CPU_MAX_BATCH` there."""
    if jax.default_backend() != "cpu" or pool_is_safe():
        return int(n)
    return min(int(n), CPU_MAX_BATCH)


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


__all__ = ["CPU_MAX_BATCH", "CPU_POOL_MIN", "map_chunks", "max_batch", "per_lane", "pool_is_safe"]
