"""Shared, compiled-once env functions: each jit of an MJX step costs 10-30 s on a CPU."""

from __future__ import annotations

import functools
import os
import shutil
import tempfile

# Tests run tiny batches, so compile time dominates. XLA's CPU backend at optimisation level 0
# compiles an MJX step ~40% faster and runs it ~2.5x slower, a good trade here; its older
# (non-MLIR) fusion emitters compile the pixel env's step in 7.8 s instead of 13.2 s (jaxlib
# 0.10.2, 2 cores) and run it no slower. Set before jax initialises its backend;
# subprocesses (xdist workers, the forced-kill resume test) inherit it.
_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
if _FLAGS not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAGS).strip()
# jax's CPU thread pool stays at 2 threads here: `import envs` would size it past jaxlib 0.10's
# LAPACK hang (envs/batching.py), which on 2 cores costs a third of the speed (test_physics.py
# 83 s with 2, 109 s with 4 threads, 2026-12-18), and the suite's programs stay at 32 envs
# anyway. Tests of that default start fresh processes without this variable.
os.environ.setdefault("PJRT_NPROC", "2")

import jax  # noqa: E402
import pytest  # noqa: E402

import envs  # noqa: E402

# One persistent compilation cache for the whole run: created by the first process that
# loads this file (pytest itself, or xdist's controller) and handed through the environment
# to the xdist workers and to the subprocesses tests start (the forced-kill resume test), so
# a program compiled by one of them is loaded by the others. A size limit switches on jax's
# file lock: no process reads an entry another is still writing. Removed at the end.
_OWNER = "REBOOT_TEST_JAX_CACHE" not in os.environ
if _OWNER:
    os.environ["REBOOT_TEST_JAX_CACHE"] = tempfile.mkdtemp(prefix="reboot-jax-cache-")
_CACHE = os.environ["REBOOT_TEST_JAX_CACHE"]
for _name, _value in (("jax_compilation_cache_dir", _CACHE),
                      ("jax_persistent_cache_min_compile_time_secs", 1.0),
                      ("jax_compilation_cache_max_size", 8 << 30)):
    jax.config.update(_name, _value)
    os.environ[_name.upper()] = str(_value)


def pytest_sessionfinish(session):
    if _OWNER:
        shutil.rmtree(_CACHE, ignore_errors=True)


BATCH = 4  # one batch size everywhere, so every test reuses the same compiled step


@functools.lru_cache(maxsize=None)
def compiled(task: str):
    """-> (env, jitted batched reset, jitted batched step) for a default-config task."""
    env = envs.make(task)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


@pytest.fixture(scope="session")
def get_compiled():
    return compiled


@pytest.fixture(scope="session")
def smoke():
    from harness import config
    return config.preset("smoke")


@pytest.fixture(scope="session")
def first_run(tmp_path_factory, smoke):
    """A finished smoke run (pixels, VICE, oracle resets): test_train checks it, test_export
    exports it (one xdist group, so one worker trains it once)."""
    from harness import train
    out = tmp_path_factory.mktemp("runs") / "pose_a"
    events = []
    rows = train.train(smoke, out, progress=lambda e, info: events.append((e, info)))
    _FIRST_RUN_EVENTS[:] = events
    return out, rows


_FIRST_RUN_EVENTS: list = []  # what `first_run` told its progress callback, in order


@pytest.fixture(scope="session")
def first_run_events(first_run):
    return list(_FIRST_RUN_EVENTS)


@pytest.fixture(scope="session")
def exported(first_run, tmp_path_factory):
    """`reboot export` of the first run: (RUN_DIR, ART_DIR)."""
    from harness import cli
    run_dir, _ = first_run
    art = tmp_path_factory.mktemp("art") / "pose_a"
    assert cli.main(["export", str(run_dir), "--out", str(art)]) == 0
    return run_dir, art


# Files that share compiled programs within a process go to one xdist worker (`make test`
# runs two with --dist loadgroup): the `compiled` envs, so each task's step compiles once;
# the state loop with two envs a seed, whose iteration the envs-per-seed tests and the
# seed-group comparison share (lanes.compiled's cache) and the scratch-lane tests load
# (same HLO, another config: the persistent cache).
_SHARED_GROUPS = {"test_env_smoke": "envs", "test_physics": "envs", "test_render": "envs",
                  "test_envs_per_seed": "loop_two_envs", "test_seed_groups": "loop_two_envs",
                  "test_scratch_arm": "loop_two_envs", "test_gt_prior_rewards": "envs",
                  "test_export": "test_train", "test_robot": "test_train",
                  "test_bad_input": "test_train"}


# The longest groups, longest first (seconds of one worker, `make test`, 2026-12-18 on an
# AVX2-only VM: 222, 221, 150, 143, 136, 89, 61; the rest under 40). xdist
# hands groups out in item order (`make test` passes --no-loadscope-reorder; its default
# orders them by test count), so these start first and the short ones fill in behind: the
# two workers' test time came out 675 and 640 s (in collection order they once ended 94 s
# apart).
_LONGEST_FIRST = ("test_train", "envs", "loop_two_envs", "test_bc_reset_loop",
                  "test_auto_reset", "test_robot_train", "test_expert", "test_bc")


def _group(item) -> str:
    name = item.module.__name__.rsplit(".", 1)[-1]
    return _SHARED_GROUPS.get(name, name)


def pytest_collection_modifyitems(config, items):
    """Skip `slow` tests unless REBOOT_SLOW=1; one xdist group per test file (module-scoped
    fixtures stay on one worker), except the files above, which form one group; the longest
    groups first (a stable sort: each file's tests stay together and in order)."""
    run_slow = os.environ.get("REBOOT_SLOW") == "1"
    skip = pytest.mark.skip(reason="slow; set REBOOT_SLOW=1 to run")
    for item in items:
        if "slow" in item.keywords and not run_slow:
            item.add_marker(skip)
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    rank = {g: i for i, g in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(_group(item), len(rank)))
