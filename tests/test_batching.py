"""CPU thread pool and batch cap, chunked maps (envs/batching.py): chunking never changes a
row's result; any batch size steps on the CPU."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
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


# the product's default: neither variable set, so `import envs` sizes the pool
_DEFAULT_POOL = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "NPROC")}


def _python(code: str, timeout: int):
    """`code` in a fresh interpreter (its own jax CPU client, the default pool); a hang
    fails the test."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, env=_DEFAULT_POOL)


def test_import_envs_sizes_the_pool_and_lifts_the_cap():
    out = _python("import os, jax, envs\nfrom envs import batching\n"
                  "print(os.environ['PJRT_NPROC'], batching.pool_is_safe(), "
                  "batching.max_batch(400))", 120)
    assert out.returncode == 0, out.stderr
    pool, safe, batch = out.stdout.split()
    assert int(pool) >= batching.CPU_POOL_MIN and (safe, batch) == ("True", "400")


def test_a_small_pool_keeps_the_cap():
    """This suite's pool (2 threads unless set otherwise, conftest) and one made before
    `import envs`."""
    assert jax.default_backend() == "cpu"
    small = int(os.environ["PJRT_NPROC"]) < batching.CPU_POOL_MIN
    assert batching.pool_is_safe() is not small
    assert batching.max_batch(8) == 8
    assert batching.max_batch(400) == (batching.CPU_MAX_BATCH if small else 400)
    out = _python("import jax; jax.numpy.zeros(1).block_until_ready()\n"
                  "from envs import batching\n"
                  "print(batching.pool_is_safe(), batching.max_batch(400))", 120)
    assert out.returncode == 0, out.stderr
    safe = (os.cpu_count() or 1) >= batching.CPU_POOL_MIN
    assert out.stdout.split() == ([str(True), "400"] if safe else [str(False), "32"])


_VMAP_STEP = """
import sys, jax, jax.numpy as jnp, envs
n = int(sys.argv[1])
for task in sys.argv[2:]:
    env = envs.make(task)
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    s = jax.jit(jax.vmap(env.step))(s, jnp.zeros((n, env.action_size)))
    print(task, n, bool(jnp.isfinite(s.reward).all()), flush=True)
"""


def _vmap_step(n: int, tasks, timeout: int):
    out = subprocess.run([sys.executable, "-c", _VMAP_STEP, str(n), *tasks],
                         capture_output=True, text=True, timeout=timeout, env=_DEFAULT_POOL)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[:-1] == [f"{t} {n} True" for t in tasks]


def test_a_plain_vmap_of_128_envs_steps_on_the_cpu():
    """A user's own `jax.vmap(env.step)` past the old 32-env cap: at 128 envs jaxlib 0.10
    hung for good on 2 cores before the pool was sized (envs/batching.py). In a fresh
    process with a deadline, so a hang is a failure, not a stuck suite."""
    _vmap_step(128, ["valve_pose_a"], timeout=300)


@pytest.mark.slow
@pytest.mark.parametrize("n", [128, 1024])
def test_every_task_steps_vmapped_on_the_cpu(n):
    _vmap_step(n, envs.TASKS, timeout=1800)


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
