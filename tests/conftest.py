"""Shared, compiled-once env functions: each jit of an MJX step costs 10-30 s on a CPU."""

from __future__ import annotations

import functools
import os
import tempfile

# Tests run tiny batches, so compile time dominates: XLA's CPU backend at optimisation level 0
# compiles an MJX step ~40% faster and runs it ~2.5x slower, a good trade here. Set before
# jax initialises its backend; subprocesses inherit it.
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                           " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402
import pytest  # noqa: E402

import envs  # noqa: E402

# One persistent compilation cache for this session, shared with the subprocesses tests
# start (the forced-kill resume test): they then load the programs instead of recompiling.
_CACHE = tempfile.mkdtemp(prefix="reboot-jax-cache-")
for _name, _value in (("jax_compilation_cache_dir", _CACHE),
                      ("jax_persistent_cache_min_compile_time_secs", 1.0)):
    jax.config.update(_name, _value)
    os.environ[_name.upper()] = str(_value)

BATCH = 4  # one batch size everywhere, so every test reuses the same compiled step


@functools.lru_cache(maxsize=None)
def compiled(task: str):
    """-> (env, jitted batched reset, jitted batched step) for a default-config task."""
    env = envs.make(task)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


@pytest.fixture(scope="session")
def get_compiled():
    return compiled


# Files whose tests share `compiled` envs: under pytest-xdist (`make test` runs two workers
# with --dist loadgroup) they go to one worker, so each task's step compiles once.
_SHARES_COMPILED = {"test_env_smoke", "test_physics", "test_render"}


def pytest_collection_modifyitems(config, items):
    """Skip `slow` tests unless REBOOT_SLOW=1; one xdist group per test file (module-scoped
    fixtures stay on one worker), except the files above, which form one group."""
    run_slow = os.environ.get("REBOOT_SLOW") == "1"
    skip = pytest.mark.skip(reason="slow; set REBOOT_SLOW=1 to run")
    for item in items:
        if "slow" in item.keywords and not run_slow:
            item.add_marker(skip)
        name = item.module.__name__.rsplit(".", 1)[-1]
        item.add_marker(pytest.mark.xdist_group("envs" if name in _SHARES_COMPILED else name))
