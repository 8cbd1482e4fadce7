"""run.scratch_seeds: from-scratch lanes in a --prior run's vmapped program. State-based
with the ground-truth reward (cheap compiles on a CPU), a synthetic prior, no training run;
its own file so pytest-xdist runs it beside tests/test_train.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from harness import config, train

STATE_GT = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True}


def test_scratch_lane_ignores_the_prior():
    """With the same compiled program, a scratch lane's parameters do not depend on what the
    prior holds, while a prior lane's do."""
    cfg = config.build("smoke", "valve_pose_a", {**STATE_GT, "run.seeds": 1,
                                                 "run.scratch_seeds": 1})
    c = train.compiled(cfg, max(cfg.run.prior_capacity, 4))
    empty = c.programs.prior.init()
    leaves, tree = jax.tree.flatten(empty.data)
    keys = jax.random.split(jax.random.PRNGKey(3), len(leaves))
    full = empty.replace(  # every slot a random transition
        data=jax.tree.unflatten(tree, [
            (jax.random.normal(k, x.shape) * 0.5).astype(x.dtype)
            if jnp.issubdtype(x.dtype, jnp.floating) else x for k, x in zip(keys, leaves)]),
        valid=jnp.ones_like(empty.valid))
    use_prior = jnp.asarray([True, False])

    def run(prior_state):
        carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(2)))
        for _ in range(2):
            carry, _ = c.iteration(carry, prior_state, {}, jnp.asarray(True), {}, use_prior)
        return [np.asarray(x) for x in jax.tree.leaves(carry.agent.critic_params)]

    with_data, without = run(full), run(empty)
    for a, b in zip(with_data, without):
        np.testing.assert_array_equal(a[1], b[1])  # the scratch lane
    assert max(np.abs(a[0] - b[0]).max() for a, b in zip(with_data, without)) > 0


def test_arm_names_and_refusals(tmp_path):
    assert train.arm_names(2, 1, True, False) == ["prior", "prior", "scratch"]
    assert train.arm_names(1, 0, False, True) == ["finetune"]
    assert train.arm_names(2, 0, False, False) == ["scratch", "scratch"]
    cfg = config.build("smoke", "valve_pose_a", {**STATE_GT, "run.scratch_seeds": 1})
    with pytest.raises(ValueError, match="scratch_seeds=1: allowed only with --prior"):
        train.train(cfg, tmp_path / "no_prior")
    assert not (tmp_path / "no_prior").exists()  # refused before anything was written
