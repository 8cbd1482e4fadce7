"""Shared, compiled-once env functions: each jit of an MJX step costs 10-30 s on a CPU."""

from __future__ import annotations

import functools
import os

import jax
import pytest

import envs

BATCH = 4  # one batch size everywhere, so every test reuses the same compiled step


@functools.lru_cache(maxsize=None)
def compiled(task: str):
    """-> (env, jitted batched reset, jitted batched step) for a default-config task."""
    env = envs.make(task)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


@pytest.fixture(scope="session")
def get_compiled():
    return compiled


def pytest_collection_modifyitems(config, items):
    if os.environ.get("REBOOT_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow; set REBOOT_SLOW=1 to run")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
